"""Does image quality explain a model's error? Evaluate crops degraded before the model.

    python experiments/degrade_probe.py --data DIR --format csv|aflw-yaw [--model M] [--n 1000]

Each crop (after the protocol framing, at the model's input size) is degraded one way at a
time: downscaled by 2 or 3 and scaled back (a small face), JPEG at quality 25, grey. If the
error barely moves, renders that are too clean are not what separates them from real faces.
Validation data only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from asgpose.evaluate import as_run, evaluate_records, load_predictor, read_dataset

DEGRADATIONS: list[tuple[str, float]] = [("none", 0), ("downscale", 2), ("downscale", 3),
                                         ("jpeg", 25), ("grey", 0)]


def degrade(crop: np.ndarray, kind: str, value: float) -> np.ndarray:
    """One ``(H, W, 3)`` uint8 BGR crop -> the same size, degraded."""
    h, w = crop.shape[:2]
    if kind == "downscale":
        small = cv2.resize(crop, (max(8, round(w / value)), max(8, round(h / value))),
                           interpolation=cv2.INTER_AREA)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    if kind == "jpeg":
        ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, int(value)])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if kind == "grey":
        return cv2.cvtColor(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    return crop


class Degraded:
    """A predictor whose crops are degraded before its own preprocessing."""

    def __init__(self, inner, kind: str, value: float):
        self.inner, self.kind, self.value = inner, kind, value
        self.input_size, self.description = inner.input_size, inner.description

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return self.inner.to_input(np.stack([degrade(c, self.kind, self.value)
                                             for c in crops_bgr]))

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.inner.predict(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--format", required=True)
    ap.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--n", type=int, default=1000, help="the first N records")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    records = read_dataset(args.format, args.data)[: args.n]
    # As asgapp runs the file (its own flip-averaging default).
    base = as_run(load_predictor(args.model, args.threads))
    print(f"{len(records)} records of {args.data}; model {base.description}")
    for kind, value in DEGRADATIONS:
        pred = base if kind == "none" else Degraded(base, kind, value)
        r = evaluate_records(pred, records, progress=False)
        bins = " / ".join(f"{b['yaw']:.2f}" for b in r["bins"].values() if b.get("yaw") is not None)
        maev = f", MAEV {r['maev']:.2f}" if r.get("maev") is not None else ""
        label = kind if kind in ("none", "grey") else f"{kind} {value:g}"
        print(f"{label:12s} yaw MAE {r['yaw']:.2f}{maev}; by |yaw| 0-30 / 30-60 / 60-99: {bins}")


if __name__ == "__main__":
    main()
