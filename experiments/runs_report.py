"""The last epoch of training runs side by side, from their metrics.jsonl (real validation first).

    python experiments/runs_report.py RUN [RUN...]
    python experiments/runs_report.py --seeds RUN [RUN...]
    python experiments/runs_report.py --seeds --paired BASE_ARM RUN [RUN...]

Prints a Markdown table: synthetic val MAE / MAEV, aflw-yaw-val yaw MAE and its |yaw| bins,
and the peer file's pitch and roll offsets (median, MAE) where the run logged them, plus the
training img/s. The arms table adds the line of predicted pitch on the peer's (slope, and the
value at peer pitch 0: ``asgpose.evaluate.pitch_line``), logged by runs from session 17 on.
Used by experiments/pipeline_parity.sh and experiments/renders_ab.sh.

``--seeds`` adds a table of arms: runs named ``NAME`` and ``NAME_sN`` (experiments/renders_ab.sh
with SEEDS) are one arm, and each figure is its mean over the arm's seeds with the spread
(min to max), so that a difference between arms can be read against the noise of one.

``--paired BASE_ARM`` adds each arm's difference from ``BASE_ARM`` seed by seed (the same
training seed on both sides: the same sample order and initial weights), with how many seeds
it was better on (errors lower, the pitch offsets nearer 0, the slope higher): a mean
difference that one seed carries shows as 1 of 3.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from pathlib import Path

#: Figures of the arms table: (title, key in :func:`figures`).
ARM_FIGURES = (("real yaw", "yaw"), ("pitch - peer median", "pitch_median"),
               ("pitch slope", "pitch_slope"), ("pitch at peer 0", "pitch_at_zero"),
               ("pitch MAE", "pitch_mae"), ("roll MAE", "roll_mae"), ("val MAEV", "maev"))
#: Which way is better, for ``--paired``: errors lower, offsets nearer 0, the slope higher.
NEARER_ZERO = ("pitch_median", "pitch_at_zero")
HIGHER = ("pitch_slope",)


def fmt(v) -> str:
    return f"{v:.2f}" if isinstance(v, int | float) else "-"


def last_epoch(run: str) -> dict | None:
    path = Path(run) / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.is_file() else []
    return json.loads(lines[-1]) if lines else None


def figures(r: dict) -> dict:
    """The comparison's numbers of one epoch record (None where the run did not log them)."""
    v, a = r.get("val", {}), r.get("aflw-yaw", {})
    p = a.get("peer") or {}
    return {"epoch": r["epoch"], "mae": v.get("mae"), "maev": v.get("maev"), "yaw": a.get("yaw"),
            "bins": [a.get("bins", {}).get(b, {}).get("yaw") for b in ("0-30", "30-60", "60-99")],
            "pitch_median": p.get("pitch_median"), "pitch_mae": p.get("pitch_mae"),
            "pitch_slope": p.get("pitch_slope"), "pitch_at_zero": p.get("pitch_at_zero"),
            "roll_median": p.get("roll_median"), "roll_mae": p.get("roll_mae"),
            "img_s": r.get("train_img_s")}


def arm_name(run: str) -> str:
    """``ab_v9ab_s2`` -> ``ab_v9ab``: the arm a seed repeat belongs to."""
    return re.sub(r"_s\d+$", "", Path(run).name)


def seed_of(run: str) -> int:
    """``ab_v9ab_s2`` -> 2, ``ab_v9ab`` -> 0 (experiments/renders_ab.sh's naming)."""
    m = re.search(r"_s(\d+)$", Path(run).name)
    return int(m.group(1)) if m else 0


def paired_table(runs: list[str], base: str) -> list[str]:
    """Each arm minus ``base``, seed by seed: mean difference, the per-seed differences, and
    on how many seeds the arm was better."""
    by: dict[str, dict[int, dict]] = {}
    for run in runs:
        r = last_epoch(run)
        if r is not None:
            by.setdefault(arm_name(run), {})[seed_of(run)] = figures(r)
    if base not in by:
        raise SystemExit(f"--paired: no finished run of arm {base!r}")
    rows = [f"| arm - {base} | seeds | " + " | ".join(t for t, _ in ARM_FIGURES) + " |",
            "|---|---|" + "---|" * len(ARM_FIGURES)]
    for arm, seeds in by.items():
        common = sorted(set(seeds) & set(by[base]))
        if arm == base or not common:
            continue
        cells = []
        for _, key in ARM_FIGURES:
            pairs = [(seeds[k][key], by[base][k][key]) for k in common
                     if isinstance(seeds[k][key], int | float)
                     and isinstance(by[base][k][key], int | float)]
            if not pairs:
                cells.append("-")
                continue
            d = [a - b for a, b in pairs]
            if key in NEARER_ZERO:
                better = sum(abs(a) < abs(b) for a, b in pairs)
            elif key in HIGHER:
                better = sum(a > b for a, b in pairs)
            else:
                better = sum(a < b for a, b in pairs)
            each = " / ".join(f"{x:+.2f}" for x in d)
            cells.append(f"{statistics.fmean(d):+.2f} ({each}; better {better} of {len(d)})")
        rows.append(f"| {arm} | {','.join(map(str, common))} | " + " | ".join(cells) + " |")
    return rows


def arms_table(runs: list[str]) -> list[str]:
    groups: dict[str, list[dict]] = {}
    for run in runs:
        r = last_epoch(run)
        if r is not None:
            groups.setdefault(arm_name(run), []).append(figures(r))
    rows = ["| arm | seeds | " + " | ".join(t for t, _ in ARM_FIGURES) + " |",
            "|---|---|" + "---|" * len(ARM_FIGURES)]
    for arm, figs in groups.items():
        cells = []
        for _, key in ARM_FIGURES:
            vals = [f[key] for f in figs if isinstance(f[key], int | float)]
            if not vals:
                cells.append("-")
                continue
            mean = statistics.fmean(vals)
            cells.append(f"{mean:.2f}" if len(vals) == 1
                         else f"{mean:.2f} ({min(vals):.2f} to {max(vals):.2f})")
        rows.append(f"| {arm} | {len(figs)} | " + " | ".join(cells) + " |")
    return rows


def main(argv: list[str]) -> None:
    seeds = "--seeds" in argv
    argv = [a for a in argv if a != "--seeds"]
    base = None
    if "--paired" in argv:
        i = argv.index("--paired")
        if i + 1 >= len(argv):
            raise SystemExit("--paired needs the name of the baseline arm")
        base = argv[i + 1]
        argv = argv[:i] + argv[i + 2:]
    runs = argv
    print("| run | epoch | val MAE | val MAEV | real yaw | bins 0-30 / 30-60 / 60-99 | "
          "pitch - peer median / MAE | roll - peer median / MAE | img/s |")
    print("|---" * 9 + "|")
    for run in runs:
        r = last_epoch(run)
        if r is None:
            print(f"| {Path(run).name} | no epoch yet |" + " |" * 7)
            continue
        f = figures(r)
        print(f"| {Path(run).name} | {f['epoch']} | {fmt(f['mae'])} | {fmt(f['maev'])} "
              f"| {fmt(f['yaw'])} | {' / '.join(fmt(b) for b in f['bins'])} | "
              f"{fmt(f['pitch_median'])} / {fmt(f['pitch_mae'])} | {fmt(f['roll_median'])} / "
              f"{fmt(f['roll_mae'])} | {fmt(f['img_s'])} |")
    if seeds:
        print()
        print("\n".join(arms_table(runs)))
    if base is not None:
        print()
        print("\n".join(paired_table(runs, base)))


if __name__ == "__main__":
    if not [a for a in sys.argv[1:] if a != "--seeds"]:
        raise SystemExit("usage: runs_report.py [--seeds] [--paired BASE_ARM] RUN [RUN...]")
    main(sys.argv[1:])
