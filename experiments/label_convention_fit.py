"""Are aflw-yaw-val's yaw labels a rigid mean-face fit of its own 21 landmarks?

    python experiments/label_convention_fit.py [--per-image SHIPPED.csv] [--focal 1200]

AFLW's pose labels were computed from its annotated 2-D points and a mean 3-D face (POSIT). If
that is what they are, a rigid fit of a mean face to the same points reproduces them, and
a model that reads real profiles "short" of the labels (the shipped file: -14 deg at 80-90,
session 20) may be reading them where a fitted face model does not. This fits MediaPipe's
canonical face (Apache-2.0 geometry; the label frame of the renders) to each crop's annotated
points (``cv2.solvePnP``, iterative, a long focal length by default: near-orthographic, as
the crops' camera is unknown), and prints, by |label yaw|, the fit's yaw against the label,
and with ``--per-image`` (``asgpose eval --per-image`` on aflw-yaw-val) the model against
both. Validation only: nothing is fitted to a model or a label; the points are the
annotators', not a model's. Needs ``../shared`` (aflw-yaw-val and the canonical face).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np

from asgpose import geometry
from asgpose.synth.head_frame import read_canonical_face

REPO = Path(__file__).resolve().parents[1]
AFLW = REPO.parent / "shared" / "data" / "aflw-yaw-val"
EDGES = (0, 10, 20, 30, 45, 60, 75, 90, 100)

#: AFLW-21 point (1-based, SOURCE.md's names; "left" = image-left, the subject's right) ->
#: canonical face vertex ids whose mean stands for it. The ears (13, 17) and the nostril
#: wings (14, 16) have no named vertex on the canonical mesh and are left out.
AFLW_TO_CANONICAL: dict[int, tuple[int, ...]] = {
    1: (70,), 2: (105,), 3: (107,),          # subject's right brow: outer, centre, inner
    4: (336,), 5: (334,), 6: (300,),         # subject's left brow: inner, centre, outer
    7: (33,), 8: (33, 133), 9: (133,),       # subject's right eye: outer, centre, inner
    10: (362,), 11: (362, 263), 12: (263,),  # subject's left eye: inner, centre, outer
    15: (4,),                                # nose tip (the most forward vertex)
    18: (61,), 19: (13, 14), 20: (291,),     # mouth: right corner, centre, left corner
    21: (152,),                              # chin (menton, the lowest vertex)
}


def model_points(canonical: np.ndarray) -> dict[int, np.ndarray]:
    """AFLW point number -> ``(3,)``. ``canonical`` is :func:`read_canonical_face`'s, already in
    OpenCV's head axes (x subject's left, y down, z into the head), so solvePnP's rotation is
    ``Q`` (docs/CONVENTIONS.md)."""
    return {k: canonical[list(ids)].mean(0) for k, ids in AFLW_TO_CANONICAL.items()}


def fit_yaw(pts2d: dict[int, np.ndarray], model: dict[int, np.ndarray], focal: float,
            size: float = 120.0) -> float:
    """Yaw (deg) of the canonical face fitted to the annotated points; NaN under 6 points."""
    keys = [k for k in model if k in pts2d]
    if len(keys) < 6:
        return float("nan")
    obj = np.array([model[k] for k in keys], np.float64)
    img = np.array([pts2d[k] for k in keys], np.float64)
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1]], np.float64)
    # Start in front of the camera at the distance that gives the face its size in the crop.
    span = np.ptp(img[:, 0]) + np.ptp(img[:, 1])
    depth = focal * (np.ptp(obj[:, 0]) + np.ptp(obj[:, 1])) / max(span, 1.0)
    best = None
    for yaw0 in (-60.0, 0.0, 60.0):  # profiles: start from either side as well as frontal
        rv = cv2.Rodrigues(geometry.to_camera_orientation(
            geometry.euler_deg_to_matrix(np.array([[0.0, yaw0, 0.0]])))[0])[0]
        tv = np.array([[0.0], [0.0], [depth]])
        ok, rv, tv = cv2.solvePnP(obj, img, K, None, rv, tv, useExtrinsicGuess=True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or tv[2, 0] <= 0:
            continue
        proj = cv2.projectPoints(obj, rv, tv, K, None)[0].reshape(-1, 2)
        err = float(np.square(proj - img).sum())
        if best is None or err < best[0]:
            best = (err, rv)
    if best is None:
        return float("nan")
    R = geometry.from_opencv_pnp(cv2.Rodrigues(best[1])[0][None], model_y_up=False)
    return float(geometry.matrix_to_euler_deg(R)[0, 1])


def read_points(labels: Path) -> tuple[list[str], np.ndarray, list[dict[int, np.ndarray]]]:
    names, yaws, pts = [], [], []
    with open(labels, newline="") as f:
        for r in csv.DictReader(f):
            names.append(r["name"])
            yaws.append(float(r["yaw_deg"]))
            pts.append({k: np.array([float(r[f"lm{k:02d}_x"]), float(r[f"lm{k:02d}_y"])])
                        for k in range(1, 22) if r[f"lm{k:02d}_x"]})
    return names, np.array(yaws), pts


def table(label: np.ndarray, cols: dict[str, np.ndarray]) -> None:
    heads = " | ".join(f"{k} MAE | {k} signed (+ = turns further)" for k in cols)
    print(f"| \\|label yaw\\| | n | {heads} |")
    print("|---|---|" + "---|---|" * len(cols))
    a = np.abs(label)
    bins = [*zip(EDGES[:-1], EDGES[1:], strict=True), (0, 100)]
    for lo, hi in bins:
        m = (a >= lo) & (a < hi) & np.all([np.isfinite(v) for v in cols.values()], axis=0)
        cells = []
        for v in cols.values():
            d = v[m] - label[m]
            cells += [f"{np.abs(d).mean():.2f}", f"{np.median(d * np.sign(label[m])):+.2f}"]
        name = "all" if (lo, hi) == (0, 100) else f"{lo}-{hi}"
        print(f"| {name} | {int(m.sum())} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=AFLW)
    ap.add_argument("--per-image", type=Path, default=None,
                    help="asgpose eval --per-image CSV of a model on aflw-yaw-val")
    ap.add_argument("--focal", type=float, default=1200.0,
                    help="focal length in crop pixels (120 px crops; long = near-orthographic)")
    args = ap.parse_args()
    canonical = REPO.parent / "shared" / "peers" / "mediapipe" / "canonical_face_model.obj"
    for need in (args.data / "labels.csv", canonical):
        if not need.is_file():  # research-only data: read from ../shared, never from the repo
            raise SystemExit(f"error: needs {need} (../shared, DATA.md)")
    names, label, pts = read_points(args.data / "labels.csv")
    model = model_points(read_canonical_face(canonical))
    fit = np.array([fit_yaw(p, model, args.focal) for p in pts])
    cols = {"fit": fit}
    if args.per_image is not None:
        with open(args.per_image, newline="") as f:
            pred = {r["name"]: float(r["pred_yaw"]) for r in csv.DictReader(f) if r["pred_yaw"]}
        cols["model"] = np.array([pred.get(n, np.nan) for n in names])
        cols["model - fit"] = label + cols["model"] - fit  # the model measured against the fit
    print(f"{int(np.isfinite(fit).sum())} of {len(fit)} crops with >= 6 points; focal "
          f"{args.focal:g} px")
    table(label, cols)


if __name__ == "__main__":
    main()
