"""Pitch against the peer file, split into a scale and an offset, from per-image CSVs.

    python experiments/pitch_vs_peer.py A.csv [B.csv ...]

Each CSV is ``asgpose eval --format aflw-yaw --per-image`` output on aflw-yaw-val. Prints,
per file: the median and MAE of predicted minus the peer's pitch (issue 22's bar), the line
of predicted pitch on the peer's (``asgpose.evaluate.pitch_line``: slope, and the value at
peer pitch 0), and the median error in bins of the peer's pitch. The set's median pitch is
-4.7 deg, so a model with slope s and no offset shows a median of about (s - 1) * -4.7.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from asgpose.evaluate import pitch_line

PEER = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "aflw-yaw-val" \
    / "peer_mediapipe_pose.csv"
EDGES = (-90, -20, -10, -5, 0, 5, 10, 20, 90)


def read_peer(path: Path) -> dict[str, float]:
    with open(path, newline="") as f:
        return {r["name"]: float(r["mp_pitch"]) for r in csv.DictReader(f) if r["mp_pitch"]}


def report(path: str, peer: dict[str, float]) -> str:
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["name"] in peer]
    pred = np.array([float(r["pred_pitch"]) for r in rows])
    ref = np.array([peer[r["name"]] for r in rows])
    e = (pred - ref + 180.0) % 360.0 - 180.0
    line = pitch_line(pred, ref)
    k = np.digitize(ref, EDGES[1:-1])
    bins = " ".join(f"{np.median(e[k == i]):+.1f}" if (k == i).any() else "-"
                    for i in range(len(EDGES) - 1))
    return (f"| {Path(path).name} | {len(e)} | {np.median(e):+.2f} | {np.abs(e).mean():.2f} | "
            f"{line['pitch_slope']:.3f} | {line['pitch_at_zero']:+.2f} | {bins} |")


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: pitch_vs_peer.py PER_IMAGE.csv [...]", file=sys.stderr)
        return 2
    if not PEER.is_file():
        print(f"error: no peer file at {PEER}", file=sys.stderr)
        return 2
    peer = read_peer(PEER)
    print("| file | n | median | MAE | slope | at peer 0 | median by peer pitch "
          + " / ".join(f"{a}..{b}" for a, b in zip(EDGES[:-1], EDGES[1:], strict=True)) + " |")
    print("|---|---|---|---|---|---|---|")
    for path in argv:
        print(report(path, peer))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
