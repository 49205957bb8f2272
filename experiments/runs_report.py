"""The last epoch of training runs side by side, from their metrics.jsonl (real validation first).

    python experiments/runs_report.py RUN [RUN...]

Prints a Markdown table: synthetic val MAE / MAEV, aflw-yaw-val yaw MAE and its |yaw| bins,
and the peer file's pitch and roll offsets (median, MAE) where the run logged them, plus the
training img/s. Used by experiments/pipeline_parity.sh and experiments/renders_ab.sh.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, int | float) else "-"


def main(runs: list[str]) -> None:
    print("| run | epoch | val MAE | val MAEV | real yaw | bins 0-30 / 30-60 / 60-99 | "
          "pitch - peer median / MAE | roll - peer median / MAE | img/s |")
    print("|---" * 9 + "|")
    for run in runs:
        path = Path(run) / "metrics.jsonl"
        lines = path.read_text().splitlines() if path.is_file() else []
        if not lines:
            print(f"| {Path(run).name} | no epoch yet |" + " |" * 7)
            continue
        r = json.loads(lines[-1])
        v, a = r.get("val", {}), r.get("aflw-yaw", {})
        bins = " / ".join(fmt(a.get("bins", {}).get(b, {}).get("yaw"))
                          for b in ("0-30", "30-60", "60-99"))
        p = a.get("peer") or {}
        print(f"| {Path(run).name} | {r['epoch']} | {fmt(v.get('mae'))} | {fmt(v.get('maev'))} "
              f"| {fmt(a.get('yaw'))} | {bins} | {fmt(p.get('pitch_median'))} / "
              f"{fmt(p.get('pitch_mae'))} | {fmt(p.get('roll_median'))} / "
              f"{fmt(p.get('roll_mae'))} | {fmt(r.get('train_img_s'))} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit("usage: runs_report.py RUN [RUN...]")
    main(sys.argv[1:])
