"""Throughput of the synthetic data writer: images per second of ``asgpose synth``.

    .venv/bin/python scripts/bench_synth.py --n 2000 --size 128 --workers 2 \
        --assets ../shared/assets/makehuman

Renders into a temporary folder (deleted afterwards) through the same code path as the CLI
(``engine.write_dataset``) and prints images/s (wall clock, asset loading in the parent excluded),
plus the CPU seconds per image over all processes: on a shared machine the wall clock measures
the neighbours, the CPU time measures the pipeline; ``workers / cpu_per_image`` is the rate on
idle cores.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS"),
                    help="MakeHuman assets folder (default $ASGPOSE_ASSETS; none: procedural)")
    args = ap.parse_args()

    from asgpose.synth.engine import DatasetSpec, write_dataset

    if args.assets:
        from asgpose.synth.makehuman import load_assets

        t = time.perf_counter()
        load_assets(args.assets)
        print(f"asset loading: {time.perf_counter() - t:.2f} s (once per run, not counted)")
    spec = DatasetSpec(n=args.n, seed=args.seed, size=args.size, assets=args.assets)
    def cpu() -> float:
        r = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        return sum(x.ru_utime + x.ru_stime for x in r)

    with tempfile.TemporaryDirectory() as d:
        t, c = time.perf_counter(), cpu()
        write_dataset(d, spec, workers=args.workers)
        dt, dc = time.perf_counter() - t, cpu() - c
    per = dc / args.n
    print(f"{args.n} images at {args.size} px, {args.workers} workers, "
          f"{'MakeHuman' if args.assets else 'procedural'} heads: {dt:.1f} s wall, "
          f"{args.n / dt:.1f} images/s (load average {os.getloadavg()[0]:.1f}); "
          f"CPU {1e3 * per:.1f} ms/image over all processes, "
          f"{args.workers / per:.0f} images/s on {args.workers} idle cores")


if __name__ == "__main__":
    main()
