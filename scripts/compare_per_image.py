"""Paired comparison of two models on the same faces: is B's yaw error really lower than A's?

    python scripts/compare_per_image.py A.csv B.csv [--boot 2000] [--seed 0]

A and B are ``asgpose eval --format aflw-yaw --per-image OUT.csv`` files of two models on one
validation set. Rows are matched by ``name``; the difference is B's absolute yaw error minus
A's, face by face, so the faces' own difficulty cancels. Prints the mean difference, its
bootstrap standard error and 95 % interval (resampling faces), overall and per |true yaw| bin
(0-30 / 30-60 / 60-99). A negative difference means B is better. The gain a ship must show
is judged on the overall interval (``docs/EXPERIMENTS.md``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

BINS = ((0.0, 30.0), (30.0, 60.0), (60.0, 99.0))


def read_errors(path: Path) -> dict[str, tuple[float, float]]:
    """name -> (true yaw, absolute yaw error) of a per-image CSV."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    missing = {"name", "true_yaw", "err_yaw"} - set(rows[0] if rows else {})
    if missing:
        raise ValueError(f"{path}: not a per-image CSV (no {', '.join(sorted(missing))})")
    return {r["name"]: (float(r["true_yaw"]), abs(float(r["err_yaw"]))) for r in rows}


def paired(a: np.ndarray, b: np.ndarray, boot: int = 2000, seed: int = 0) -> dict:
    """Mean of ``b - a`` ``(N,)`` with the bootstrap standard error and 95 % interval."""
    d = np.asarray(b, np.float64) - np.asarray(a, np.float64)
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), (boot, len(d)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"n": int(len(d)), "mean": float(d.mean()), "se": float(means.std(ddof=1)),
            "ci": (float(lo), float(hi))}


def compare(a: dict, b: dict, boot: int = 2000, seed: int = 0) -> dict:
    """Overall and per-bin :func:`paired` results of two :func:`read_errors` tables."""
    names = sorted(set(a) & set(b))
    if not names:
        raise ValueError("the two files share no face")
    true = np.array([a[n][0] for n in names])
    ea = np.array([a[n][1] for n in names])
    eb = np.array([b[n][1] for n in names])
    out = {"all": paired(ea, eb, boot, seed), "mae_a": float(ea.mean()), "mae_b": float(eb.mean())}
    for lo, hi in BINS:
        m = (np.abs(true) >= lo) & (np.abs(true) < hi)
        if m.any():
            out[f"{lo:.0f}-{hi:.0f}"] = paired(ea[m], eb[m], boot, seed)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--boot", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        res = compare(read_errors(args.a), read_errors(args.b), args.boot, args.seed)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"yaw MAE: A {res['mae_a']:.3f}, B {res['mae_b']:.3f} on {res['all']['n']} faces")
    for key in ["all"] + [f"{lo:.0f}-{hi:.0f}" for lo, hi in BINS]:
        if key in res:
            r = res[key]
            print(f"B - A {key:>6}: {r['mean']:+.3f} (se {r['se']:.3f}, 95 % "
                  f"[{r['ci'][0]:+.3f}, {r['ci'][1]:+.3f}], {r['n']} faces)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
