"""How much of a full-pose Euler MAE is the decomposition's jump at |yaw| = 90 degrees.

    asgpose eval --data DIR --format csv --per-image rows.csv
    python experiments/euler_branches.py rows.csv [--edges 0 30 60 80 90 100]

A rotation has two Euler triplets, ``(p, y, r)`` and ``(p+180, 180-y, r+180)``; the
decomposition keeps the one with |yaw| <= 90, so a label and a prediction a few degrees
apart on either side of 90 differ by ~180 degrees in pitch and roll. This prints the papers'
MAE (no wrap-around, ``asgpose.geometry.euler_errors_deg``), the part of it from faces whose
label and prediction sit on different branches, and the error with the prediction's triplet
nearest the label (``euler_errors_nearest_branch_deg``), per |yaw| bin. A diagnostic of the
metric, not a benchmark figure: the reported MAE stays the papers'.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from asgpose import geometry

ANGLES = ("pitch", "yaw", "roll")


def read_rows(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-image CSV of ``asgpose eval`` -> (pred (N, 3), true (N, 3), maev (N,)) in degrees."""
    with path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if not r.get("missed")]
    need = [f"{k}_{a}" for k in ("pred", "true") for a in ANGLES] + ["maev"]
    if not rows or any(k not in rows[0] or rows[0][k] in ("", None) for k in need):
        raise SystemExit(f"error: {path}: not a full-pose per-image CSV of asgpose eval "
                         f"(needs {', '.join(need)})")
    pred = np.array([[float(r[f"pred_{a}"]) for a in ANGLES] for r in rows])
    true = np.array([[float(r[f"true_{a}"]) for a in ANGLES] for r in rows])
    return pred, true, np.array([float(r["maev"]) for r in rows])


def fmt(e: np.ndarray) -> str:
    m = e.mean(axis=0)
    return f"{e.mean():6.2f} {m[0]:6.2f} {m[1]:6.2f} {m[2]:6.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rows", type=Path, help="per-image CSV from asgpose eval --per-image")
    ap.add_argument("--edges", type=float, nargs="+", default=[0, 30, 60, 80, 90, 100],
                    help="|yaw| bin edges, degrees (the label's yaw, unfolded past 90)")
    args = ap.parse_args()
    if not args.rows.is_file():
        raise SystemExit(f"error: {args.rows}: no such file")
    pred, true, maev = read_rows(args.rows)
    paper = geometry.euler_errors_deg(pred, true)
    near = geometry.euler_errors_nearest_branch_deg(pred, true)
    far_t, far_p = np.abs(true[:, 0]) > 90, np.abs(pred[:, 0]) > 90
    split = far_t != far_p
    n = len(pred)
    print(f"{n} faces; labels on the far branch (|yaw| > 90): {far_t.sum()}, predictions: "
          f"{far_p.sum()}, on different branches: {split.sum()}")
    split_maev = maev[split].mean() if split.any() else 0.0
    print(f"papers' MAE {paper.mean():.2f}, of which the split faces contribute "
          f"{paper[split].sum() / (3 * n):.2f} (their MAEV {split_maev:.2f}); "
          f"nearest-branch MAE {near.mean():.2f}")
    # The label's yaw seen from the front: a far-branch label (180-y) is |yaw| past 90.
    ay = np.where(far_t, 180.0 - np.abs(true[:, 1]), np.abs(true[:, 1]))
    print(f"{'|yaw| bin':>10} {'n':>5} | {'papers MAE  pitch    yaw   roll':>27} | "
          f"{'nearest MAE pitch    yaw   roll':>27} | {'MAEV':>5}")
    for lo, hi in zip(args.edges[:-1], args.edges[1:], strict=True):
        m = (ay >= lo) & (ay < hi)
        if not m.any():
            continue
        print(f"{lo:4.0f}-{hi:<5.0f} {m.sum():5d} | {fmt(paper[m])} | {fmt(near[m])} | "
              f"{maev[m].mean():5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
