"""Milliseconds per ``render_head`` call at 128 and 224 px, one thread.

    .venv/bin/python scripts/bench_render.py [--assets DIR] [--n 100]

Reports CPU time (``time.process_time``: unaffected by other jobs waiting for the core) and
wall time, for the procedural head and, when ``--assets`` (default ``$ASGPOSE_ASSETS``) is a
MakeHuman folder, for sampled MakeHuman heads with hair. Poses are uniform in yaw +-90,
pitch +-40, roll +-30; the render is the protocol crop of a 640x480 camera.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from asgpose import geometry  # noqa: E402
from asgpose.synth.camera import perspective_camera  # noqa: E402
from asgpose.synth.render import render_head  # noqa: E402


def bench(heads, size: int, ssaa: int, n: int, seed: int = 0) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    cam = perspective_camera(640, 480, 40.0)
    poses = geometry.euler_deg_to_matrix(
        np.stack([rng.uniform(-40, 40, n), rng.uniform(-90, 90, n), rng.uniform(-30, 30, n)], 1))
    render_head(heads[0], poses[0], cam, size=size, ssaa=ssaa)  # compile / load cache
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(n):
        render_head(heads[k % len(heads)], poses[k], cam, size=size, ssaa=ssaa)
    return ((time.process_time() - c0) / n * 1e3, (time.perf_counter() - w0) / n * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS", ""))
    ap.add_argument("--n", type=int, default=100)
    args = ap.parse_args()
    from asgpose.synth.mesh import procedural_head

    sets = {"procedural": [procedural_head(s) for s in range(4)]}
    if args.assets and os.path.isdir(args.assets):
        from asgpose.synth.makehuman import load_assets

        assets = load_assets(args.assets)
        rng = np.random.default_rng(0)
        sets["makehuman"] = [assets.sample(rng) for _ in range(4)]
        tri = np.mean([len(h.faces) for h in sets["makehuman"]])
        print(f"makehuman heads: {tri:.0f} triangles on average (head, eyes, brows, hair)")
    print(f"{'head':12s} {'size':>5s} {'ssaa':>4s} {'cpu ms':>8s} {'wall ms':>8s}")
    for name, heads in sets.items():
        for size in (128, 224):
            for ssaa in (1, 2):
                cpu, wall = bench(heads, size, ssaa, args.n)
                print(f"{name:12s} {size:5d} {ssaa:4d} {cpu:8.2f} {wall:8.2f}")


if __name__ == "__main__":
    main()
