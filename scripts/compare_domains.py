"""Where the renders differ from real faces: landmark layout, brightness, sharpness.

    python scripts/compare_domains.py [--aflw DIR] [--synth DATASET] [--assets DIR] [--n N]

1. **Frontal landmark layout.** The 21 AFLW face points in units of their own box (x, y in
   [0, 1]; medians), for the near-frontal faces of ``aflw-yaw-val`` (|yaw| < 12) and for
   synthetic heads (``--identities`` MakeHuman heads at |pitch|, |yaw|, |roll| < 12, projected
   with the renderer's camera model; no image is rendered). A landmark that sits elsewhere
   on the renders than on real faces moves every synthetic crop's framing.
2. **Image statistics.** Grey level of the central half of the crop and sharpness (variance of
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


def aflw_frontal_points(root: Path) -> np.ndarray:
    pts = []
    with open(root / "labels.csv", newline="") as f:
        for r in csv.DictReader(f):
            if abs(float(r["yaw_deg"])) >= 12:
                continue
            p = []
            for i in range(1, 22):
                x, y = r[f"lm{i:02d}_x"], r[f"lm{i:02d}_y"]
                ok = x != "" and y != "" and float(x) >= 0
                p.append([float(x), float(y)] if ok else [np.nan, np.nan])
            pts.append(p)
    return np.asarray(pts)


def synth_frontal_points(assets: Path, identities: int, per_identity: int = 4) -> np.ndarray:
    heads = engine.HeadSource(str(assets))
    rng = np.random.default_rng(0)
    pts = []
    for ident in range(identities):
        inst = heads.get(0, ident, "val")
        for _ in range(per_identity):
            R = geometry.euler_deg_to_matrix(rng.uniform(-12, 12, 3))
            cam, t = scene.sample_camera(rng)
            Q, t = place_head(inst, R, cam, t, pose_frame="apparent")
            pts.append(face_points_2d(inst, Q, t, cam))
    return np.asarray(pts)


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
        real = np.nanmedian(box_units(aflw_frontal_points(a.aflw)), axis=0)
        syn = np.nanmedian(box_units(synth_frontal_points(a.assets, a.identities)), axis=0)
    print("frontal landmark layout, box units (median x, y): aflw-yaw-val | renders")
    for k, name in enumerate(AFLW21_NAMES):
        print(f"  {name:18s} ({real[k, 0]:.2f}, {real[k, 1]:.2f}) | "
              f"({syn[k, 0]:.2f}, {syn[k, 1]:.2f})")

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
