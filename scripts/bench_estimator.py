"""Benchmark (not a test): the pose stage alone, several model files interleaved.

    python scripts/bench_estimator.py MODEL.onnx [MODEL.onnx ...] [--faces 1] [--runs 200]
                                      [--rounds 5] [--threads 2]

Each round runs every file ``--runs`` times on the same crops (``PoseEstimator.estimate``:
crop, preprocessing, the network with the file's own flip averaging, post-processing and
the confidence, which for a file with a points head includes the points' fit), the files
in a rotating order, so a change in the machine's load hits each alike. Printed: the CPU
model, and per file the median over rounds of the milliseconds per call, and the ratio of
each file's median to the first file's. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np


def main() -> int:
    from asgapp.estimator import PoseEstimator
    from bench_synth_versions import cpu_model  # this folder: the scripts' one lscpu reader

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", type=Path, nargs="+")
    ap.add_argument("--faces", type=int, default=1, help="faces per call")
    ap.add_argument("--runs", type=int, default=200, help="calls per file per round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    ests = [PoseEstimator(m, threads=a.threads) for m in a.models]
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (480, 640, 3), np.uint8)
    boxes = np.array([[100 + 60 * i, 100, 260 + 60 * i, 260] for i in range(a.faces)],
                     np.float64)
    for e in ests:  # warm-up: first-run allocations
        for _ in range(10):
            e.estimate(frame, boxes)
    ms: list[list[float]] = [[] for _ in ests]
    for r in range(a.rounds):
        order = [(r + i) % len(ests) for i in range(len(ests))]
        for i in order:
            t = time.perf_counter()
            for _ in range(a.runs):
                ests[i].estimate(frame, boxes)
            ms[i].append((time.perf_counter() - t) / a.runs * 1e3)
    print(f"CPU: {cpu_model()}; {a.faces} face(s) per call, {a.runs} calls x {a.rounds} "
          f"rounds, {a.threads} threads")
    print("| file | ms per call (median of rounds) | rounds | vs the first |")
    print("|---|---|---|---|")
    base = statistics.median(ms[0])
    for m, t in zip(a.models, ms, strict=True):
        med = statistics.median(t)
        print(f"| {m.name} | {med:.3f} | {' / '.join(f'{v:.3f}' for v in t)} | "
              f"{med / base:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
