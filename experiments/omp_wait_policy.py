"""How OpenMP's wait policy changes the training step on this CPU (session 10).

    python experiments/omp_wait_policy.py [--rounds 2] [--steps 15] [--case resnet18_half:128]

Runs ``scripts/bench_train_step.py`` (the pure step, ``amp: auto``) once per policy and round,
interleaved, each in a fresh process (the policy is read when OpenMP starts): OpenMP's default
(spin a while, then sleep), ``OMP_WAIT_POLICY=PASSIVE`` (sleep at once; what
``scripts/train_default.sh`` used to set) and ``ACTIVE`` (spin). Prints img/s per round and the
median per policy. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
POLICIES = ("default", "PASSIVE", "ACTIVE")


def run_once(policy: str, case: str, steps: int) -> float:
    env = dict(os.environ)
    env.pop("OMP_WAIT_POLICY", None)
    if policy != "default":
        env["OMP_WAIT_POLICY"] = policy
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "bench_train_step.py"),
                          "--cases", case, "--precision", "auto", "--steps", str(steps),
                          "--rounds", "1"], env=env, capture_output=True, text=True,
                         check=True).stdout
    # The last line of bench_train_step's table: "| CASE | PURE |".
    m = re.search(r"^\|[^|]+\| (\d+) \|\s*$", out, re.MULTILINE)
    if m is None:
        raise SystemExit(f"error: no rate in bench_train_step's output:\n{out}")
    return float(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--case", default="resnet18_half:128")
    args = ap.parse_args()
    rates: dict[str, list[float]] = {p: [] for p in POLICIES}
    for r in range(args.rounds):
        for p in POLICIES:
            rates[p].append(run_once(p, args.case, args.steps))
            print(f"round {r + 1}: {p}: {rates[p][-1]:.0f} img/s", flush=True)
    print(f"| OMP_WAIT_POLICY | {args.case} pure step, median img/s |\n|---|---|")
    for p in POLICIES:
        print(f"| {p} | {statistics.median(rates[p]):.0f} |")


if __name__ == "__main__":
    main()
