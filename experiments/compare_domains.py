"""Where the renders differ from real faces: landmark layout, brightness, sharpness.

    python experiments/compare_domains.py [--aflw DIR] [--synth DATASET] [--assets DIR] [--n N]

1. **Frontal landmark layout.** The 21 AFLW face points in units of their own box (x, y in
   [0, 1]; medians), for the near-frontal faces of ``aflw-yaw-val`` (|yaw| < 12) and for
   synthetic heads (``--identities`` MakeHuman heads at |pitch|, |yaw|, |roll| < 12, projected
   with the renderer's camera model; no image is rendered). A landmark that sits elsewhere
   on the renders than on real faces moves every synthetic crop's framing.
2. **Visibility by yaw.** Per |yaw| bin, how often AFLW's annotators marked the ears, eye
   corners, nose tip, mouth centre and chin (faces mirrored so the near side is the left), and
   the median height / width of the marked points' box, against synthetic heads at that yaw
   (pitch, roll spread like real faces). The marked points frame every crop, so a point the
   renderer hides where annotators mark it (an ear, the nose tip at profile) moves the framing.
3. **Image statistics.** Grey level of the central half of the crop and sharpness (variance of
   the Laplacian), 10th / 50th / 90th percentiles, over the first ``--n`` images of
   ``aflw-yaw-val`` and of a rendered dataset folder (``asgpose synth --out``).

Research-only data (aflw-yaw-val) is read, never written. Prints plain tables.
"""

from __future__ import annotations

import argparse
import csv
import os
import warnings
from pathlib import Path

import cv2
import numpy as np

from asgpose import geometry
from asgpose.synth import engine, scene
from asgpose.synth.mesh import AFLW21_NAMES
from asgpose.synth.render import face_points_2d, place_head

REPO = Path(__file__).resolve().parents[1]


def box_units(points: np.ndarray) -> np.ndarray:
    """``(N, K, 2)`` points (NaN: hidden) -> the same in units of each row's visible box."""
    lo, hi = np.nanmin(points, axis=1, keepdims=True), np.nanmax(points, axis=1, keepdims=True)
    return (points - lo) / np.maximum(hi - lo, 1e-9)


def aflw_points(root: Path) -> tuple[np.ndarray, np.ndarray]:
    """Yaw ``(N,)`` and the 21 face points ``(N, 21, 2)`` (NaN: not marked) of aflw-yaw-val."""
    yaw, pts = [], []
    with open(root / "labels.csv", newline="") as f:
        for r in csv.DictReader(f):
            p = []
            for i in range(1, 22):
                x, y = r[f"lm{i:02d}_x"], r[f"lm{i:02d}_y"]
                ok = x != "" and y != "" and float(x) >= 0
                p.append([float(x), float(y)] if ok else [np.nan, np.nan])
            yaw.append(float(r["yaw_deg"]))
            pts.append(p)
    return np.asarray(yaw), np.asarray(pts)


def synth_points(assets: Path, identities: int, yaw_bins: list[tuple[float, float]],
                 per_bin: int = 3, frontal_tilt: float = 12.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Yaw ``(N,)`` and projected face points ``(N, 21, 2)`` of synthetic heads (no render).

    Per identity and yaw bin, ``per_bin`` poses: yaw uniform in the bin, pitch / roll from
    N(0, 10) / N(0, 6) (real faces' spread), or uniform within ``frontal_tilt`` for a bin
    starting at 0 with an end at or below ``frontal_tilt`` (the frontal layout).
    """
    heads = engine.HeadSource(str(assets))
    rng = np.random.default_rng(0)
    yaw, pts = [], []
    for ident in range(identities):
        inst = heads.get(0, ident, "val")
        for lo, hi in yaw_bins:
            for _ in range(per_bin):
                if hi <= frontal_tilt:
                    ang = rng.uniform(-frontal_tilt, frontal_tilt, 3)
                else:
                    ang = np.array([rng.normal(0, 10), rng.uniform(lo, hi), rng.normal(0, 6)])
                cam, t = scene.sample_camera(rng)
                Q, t = place_head(inst, geometry.euler_deg_to_matrix(ang), cam, t,
                                  pose_frame="apparent")
                yaw.append(ang[1])
                pts.append(face_points_2d(inst, Q, t, cam))
    return np.asarray(yaw), np.asarray(pts)


def mirror_to_positive_yaw(yaw: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points of negative-yaw faces mirrored (x -> -x, left <-> right names): the near side is
    then always the subject's left."""
    swap = [AFLW21_NAMES.index(n.replace("left", "@").replace("right", "left")
                               .replace("@", "right")) for n in AFLW21_NAMES]
    out = pts.copy()
    neg = yaw < 0
    out[neg, :, 0] = -pts[neg, :, 0]
    out[neg] = out[neg][:, swap]
    return out


#: Points shown in the visibility table (after mirroring: left = near side).
VISIBILITY_POINTS = ("left_ear", "right_ear", "left_eye_outer", "right_eye_outer",
                     "right_eye_center", "nose_tip", "mouth_center", "chin")
YAW_BINS = [(0, 15), (15, 30), (30, 45), (45, 60), (60, 75), (75, 85), (85, 100)]


def print_visibility(real: tuple[np.ndarray, np.ndarray], syn: tuple[np.ndarray, np.ndarray]
                     ) -> None:
    print("visibility by |yaw| (fraction of faces with the point marked; near side = left) "
          "and the marked-point box height / width (median): aflw-yaw-val / renders")
    print("  |yaw|     box h/w    " + " ".join(f"{n[:12]:>12s}" for n in VISIBILITY_POINTS))
    cols = [AFLW21_NAMES.index(n) for n in VISIBILITY_POINTS]
    stats = []
    for yaw, pts in (real, syn):
        p = mirror_to_positive_yaw(yaw, pts)
        vis = np.isfinite(p[..., 0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            size = np.nanmax(p, axis=1) - np.nanmin(p, axis=1)
        stats.append((np.abs(yaw), vis, size[:, 1] / np.maximum(size[:, 0], 1e-9)))
    for lo, hi in YAW_BINS:
        row = []
        for ay, vis, hw in stats:
            m = (ay >= lo) & (ay < hi)
            row.append((np.median(hw[m]), vis[m][:, cols].mean(axis=0)))
        (hr, vr), (hs, vs) = row
        print(f"  {lo:2d}-{hi:<3d}  {hr:4.2f} / {hs:4.2f}  "
              + " ".join(f"{a:5.2f}/{b:4.2f}".rjust(12) for a, b in zip(vr, vs, strict=True)))


def image_stats(paths: list[Path]) -> np.ndarray:
    """``(N, 2)``: central grey mean, variance of the Laplacian."""
    out = []
    for p in paths:
        img = cv2.imread(str(p))
        if img is None:
            continue
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        h, w = g.shape
        out.append([g[h // 4:3 * h // 4, w // 4:3 * w // 4].mean(),
                    cv2.Laplacian(g, cv2.CV_32F).var()])
    return np.asarray(out)


def synth_images(root: Path, n: int) -> list[Path]:
    paths = []
    for folder, row in engine.iter_dataset_rows(root):
        paths.append(folder / row["image"])
        if len(paths) >= n:
            break
    return paths


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--aflw", type=Path, default=REPO.parent / "shared" / "data" / "aflw-yaw-val")
    ap.add_argument("--synth", type=Path, default=None,
                    help="a rendered dataset folder for the image statistics")
    ap.add_argument("--assets", type=Path, default=Path(os.environ.get(
        "ASGPOSE_ASSETS", REPO.parent / "shared" / "assets" / "makehuman")))
    ap.add_argument("--identities", type=int, default=40)
    ap.add_argument("--n", type=int, default=1500)
    a = ap.parse_args()
    if not (a.aflw / "labels.csv").is_file():
        raise SystemExit(f"compare_domains: no {a.aflw}/labels.csv")

    with warnings.catch_warnings():  # a point hidden in every view (the ears) is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        real_all = aflw_points(a.aflw)
        syn_all = synth_points(a.assets, a.identities, YAW_BINS)
        _, front_pts = synth_points(a.assets, a.identities, [(0, 12)], per_bin=4)
        real = np.nanmedian(box_units(real_all[1][np.abs(real_all[0]) < 12]), axis=0)
        syn = np.nanmedian(box_units(front_pts), axis=0)
    print("frontal landmark layout, box units (median x, y): aflw-yaw-val | renders")
    for k, name in enumerate(AFLW21_NAMES):
        print(f"  {name:18s} ({real[k, 0]:.2f}, {real[k, 1]:.2f}) | "
              f"({syn[k, 0]:.2f}, {syn[k, 1]:.2f})")

    print_visibility(real_all, syn_all)

    crops = sorted((a.aflw / "AFLW_GT_crop").glob("*.jpg"))[: a.n]
    sets = [("aflw-yaw-val", image_stats(crops))]
    if a.synth is not None:
        sets.append((str(a.synth), image_stats(synth_images(a.synth, a.n))))
    print("image statistics, p10 / p50 / p90: centre grey | Laplacian variance")
    for name, s in sets:
        g = np.percentile(s[:, 0], [10, 50, 90])
        lap = np.percentile(s[:, 1], [10, 50, 90])
        print(f"  {name}: n {len(s)}  {g[0]:.0f} / {g[1]:.0f} / {g[2]:.0f} | "
              f"{lap[0]:.0f} / {lap[1]:.0f} / {lap[2]:.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
