"""CPU cost per image of engine VERSION 5 and VERSION 6, measured interleaved.

    nice -n 19 .venv/bin/python scripts/bench_synth_versions.py --rounds 6 --identities 2 \
        --assets ../shared/assets/makehuman

Each round renders the same samples with each version, image by image in turn, in this
process and one thread (what one ``asgpose synth`` worker does per chunk: ``render_sample``
and the JPEG encoding), and charges each version the CPU time (``time.process_time``) it used. A
round's samples are whole identity blocks (``engine.SAMPLES_PER_IDENTITY``) with a new
identity each, so the per-identity work (sampling the head, painting its textures) is
amortised as in a dataset run. CPU time, not wall time: the machine this was written on is
shared with a training run, whose load changes the wall clock from minute to minute and the
CPU time far less; interleaving the versions spreads what remains over both alike.
Prints ms per image per version (the median round and the total), the V6 / V5 ratio, and the
CPU model.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    """lscpu's "Model name" ("unknown" where lscpu is missing)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def render_cpu(heads, index: int, seed: int, size: int, quality: int = 95) -> float:
    """CPU seconds this process spends rendering and encoding sample ``index``."""
    import cv2

    from asgpose.synth.engine import render_sample

    c = time.process_time()
    s = render_sample(index, seed, size, "train", heads=heads)
    ok, _ = cv2.imencode(".jpg", s.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS",
                                                       str(REPO / "../shared/assets/makehuman")))
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--identities", type=int, default=2, help="identity blocks per round")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--versions", default="5,6")
    a = ap.parse_args()

    import cv2

    from asgpose.synth import appearance, engine
    from asgpose.synth.makehuman import load_assets

    cv2.setNumThreads(1)
    versions = a.versions.split(",")
    mh = load_assets(a.assets)
    pos = mh.surface_map()  # once per worker process: not per image
    heads = {v: engine.HeadSource(a.assets, version=v) for v in versions}
    for v in versions:  # warm-up: numba's kernels (not counted), the facial hair's included
        render_cpu(heads[v], 0, a.seed + 10_000, a.size)
    appearance.paint_skin(np.zeros(pos.shape[:2] + (4,), np.uint8), pos, mh.face_regions,
                          appearance.Look(facial_hair="stubble", facial_hair_density=0.5))
    block = engine.SAMPLES_PER_IDENTITY * a.identities
    # Every identity's texture files read once (not counted): ``load_texture`` caches them
    # per process, so the version that met a file first would pay ~1 s of PNG decoding for
    # both; a long run reads each of the few dozen files once in all.
    warm = engine.HeadSource(a.assets, version=versions[0], cache_size=1)
    for ident in range(a.rounds * a.identities):
        warm.get(a.seed, ident)
    per: dict[str, list[float]] = {v: [] for v in versions}
    for r in range(a.rounds):
        cpu = dict.fromkeys(versions, 0.0)
        for i in range(r * block, (r + 1) * block):
            # Image by image, alternating which version goes first: the neighbours' load
            # changes within seconds, and then hits both versions alike.
            for v in versions if i % 2 == 0 else versions[::-1]:
                cpu[v] += render_cpu(heads[v], i, a.seed, a.size)
        for v in versions:
            per[v].append(1e3 * cpu[v] / block)
        print(f"round {r}: " + ", ".join(f"V{v} {per[v][-1]:.2f}" for v in versions)
              + " ms/image", flush=True)
    print(f"CPU: {cpu_model()}; {a.rounds} rounds x {block} images at {a.size} px, one thread")
    for v in versions:
        print(f"V{v}: {np.median(per[v]):.2f} ms/image (median round), "
              f"{np.mean(per[v]):.2f} (all rounds)")
    base = versions[0]
    for v in versions[1:]:
        ratio = np.mean(per[v]) / np.mean(per[base])
        print(f"ratio V{v} / V{base}: {ratio:.3f} (all rounds), "
              f"{np.median(np.divide(per[v], per[base])):.3f} (median of rounds)")


if __name__ == "__main__":
    main()
