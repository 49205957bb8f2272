"""Report of ``experiments/runtime_decode_ab.sh``: each short-recipe run read raw and as shipped.

    python experiments/runtime_decode_report.py OUT

One row per run and decode (``t1``: T 1, no flip, the training monitor's reading; ``t0.1f``:
T 0.1 with flip averaging, the shipped file's decode), with aflw-yaw-val yaw MAE and, against
the peer file, the pitch median, pitch MAE, slope and value at peer pitch 0, and roll MAE;
then the mean over runs of each decode and of the paired difference (shipped minus raw).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

DECODES = ("t1", "t0.1f")
COLUMNS = ("yaw", "pitch_median", "pitch_mae", "pitch_slope", "pitch_at_zero", "roll_mae")


def figures(path: Path) -> dict[str, float]:
    """The report's columns from one ``asgpose eval --json`` file."""
    r = json.loads(path.read_text())
    peer = r["peer"]
    return {"yaw": r["yaw"], **{k: peer[k] for k in COLUMNS[1:]}}


def main(argv: list[str]) -> int:
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: runtime_decode_report.py OUT (the folder runtime_decode_ab.sh wrote)",
              file=sys.stderr)
        return 2
    runs = sorted(d for d in Path(argv[0]).iterdir()
                  if d.is_dir() and all((d / f"{a}.json").is_file() for a in DECODES))
    if not runs:
        print(f"error: no finished run in {argv[0]}", file=sys.stderr)
        return 2
    head = "| run | decode | yaw | pitch median | pitch MAE | slope | at peer 0 | roll MAE |"
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    table = {a: [] for a in DECODES}
    for d in runs:
        for a in DECODES:
            f = figures(d / f"{a}.json")
            table[a].append([f[k] for k in COLUMNS])
            print(f"| {d.name} | {a} | " + " | ".join(f"{v:+.2f}" if "median" in k or "zero" in k
                                                      else f"{v:.2f}" for k, v in f.items()) + " |")
    means = {a: np.mean(table[a], axis=0) for a in DECODES}
    diff = np.array(table["t0.1f"]) - np.array(table["t1"])
    print(f"\nmean of {len(runs)} runs:")
    for a in DECODES:
        print(f"| {a} | " + " | ".join(f"{v:.2f}" for v in means[a]) + " |")
    print("| t0.1f - t1 | " + " | ".join(f"{v:+.2f}" for v in diff.mean(axis=0)) + " |")
    better = (diff[:, 0] < 0).sum()
    print(f"yaw better with the shipped decode in {better} of {len(runs)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
