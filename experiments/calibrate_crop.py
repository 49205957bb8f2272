"""Fit asgpose.crop.DETECTION_SCALE / DETECTION_SHIFT so YuNet boxes frame faces like training.

Training crops are the landmark protocol (``crop.landmark_crop_box``: box of the visible AFLW
``pt2d`` points grown by 0.6 of its size on each side). The runtime has only the detector
box, and crops a square of side ``scale * max(w, h)`` centred at the box centre plus
``shift * side``. On each AFLW2000 fixture (research-only data, read from ../shared at run
time, nothing written) this takes the highest-scoring YuNet face and the protocol box
(unclipped) and fits, robustly (medians):

    scale   = median( ((w_l + h_l) / 2) / max(w_d, h_d) )
    shift_x = median( (cx_l - cx_d) / (scale * max(w_d, h_d)) ), same for y

Usage: python experiments/calibrate_crop.py [--fixtures DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import scipy.io
from asgapp.detector import YuNet, iou_matrix

from asgpose import crop

DEFAULT = Path(__file__).resolve().parents[2] / "shared/data/pose-fixtures/aflw2000-16"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fixtures", type=Path, default=DEFAULT)
    args = ap.parse_args()
    det = YuNet(threads=1)
    rows = []
    for jpg in sorted(args.fixtures.glob("*.jpg")):
        img = cv2.imread(str(jpg))
        pt2d = scipy.io.loadmat(str(jpg.with_suffix(".mat")))["pt2d"].T  # (N, 2)
        target = crop.landmark_crop_box(pt2d)  # unclipped: the geometry, not the image edge
        d = det.detect(img)
        if len(d) == 0:
            print(f"{jpg.name}: no face found")
            continue
        b = d.boxes[0]
        rows.append((jpg.name, b, target))
    sd = np.array([max(b[2] - b[0], b[3] - b[1]) for _, b, _ in rows])
    wl = np.array([t[2] - t[0] for *_, t in rows])
    hl = np.array([t[3] - t[1] for *_, t in rows])
    cd = np.array([[(b[0] + b[2]) / 2, (b[1] + b[3]) / 2] for _, b, _ in rows])
    cl = np.array([[(t[0] + t[2]) / 2, (t[1] + t[3]) / 2] for *_, t in rows])
    scale = float(np.median((wl + hl) / 2 / sd))
    shift = np.median((cl - cd) / (scale * sd[:, None]), axis=0)
    print(f"{len(rows)} faces; fitted DETECTION_SCALE = {scale:.3f}, "
          f"DETECTION_SHIFT = ({shift[0]:.3f}, {shift[1]:.3f})")
    for label, s, sh in (("current", crop.DETECTION_SCALE, crop.DETECTION_SHIFT),
                         ("fitted", scale, tuple(shift))):
        ious = [float(iou_matrix(crop.square_box(b, s, sh)[None], t[None])[0, 0])
                for _, b, t in rows]
        print(f"  {label:8s} scale {s:.3f} shift ({sh[0]:+.3f}, {sh[1]:+.3f}): IoU with the "
              f"protocol box mean {np.mean(ious):.3f}, min {np.min(ious):.3f}")


if __name__ == "__main__":
    main()
