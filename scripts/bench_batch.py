"""Benchmark (not a test): ``asgapp batch --engine ray`` against the local engine, same folder.

Issue #18's bar: Ray with N actors reaches at least 90 % of the local engine's throughput with
N workers (N = 2 on the project's 2-core machine), measured in one run. Each round runs both
engines on the same folder into fresh output folders, the order alternating between rounds
(local, ray, then ray, local, ...) so that a drift in the machine's load hits both alike. A
round's throughput is its batch Summary's FPS: all frames / wall time of ``asgapp.batch.run``,
which includes starting the workers and loading the models in both engines (the local pool's
processes, Ray's actors), not starting Ray itself: the script starts (or joins, ``--address``)
the Ray cluster once, before the rounds, as a user's cluster is up before a batch.

Input: ``--in DIR`` (a folder of videos), else ``--clips`` copies of the committed sample clip
(``samples/synth_clip.mp4``, 640x480, two faces), each ``--frames`` frames long (looped),
written to a temporary folder. Model: ``--model PATH``, else the shipped default.

Usage:
    python scripts/bench_batch.py [--in DIR | --clips 8 --frames 400] [--model M.onnx]
                                  [--workers 2] [--threads 1] [--rounds 3] [--det-size 640]
                                  [--address HOST:PORT]

Prints each round's FPS per engine, the medians, the ratio ray / local and whether the bar
holds; the first round also checks that both engines wrote the same bytes.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BAR = 0.90


def make_clips(folder: Path, clips: int, frames: int) -> Path:
    """``clips`` recordings of ``frames`` frames each from the sample clip (looped, each
    starting at another frame so that no two are the same file)."""
    import cv2

    cap = cv2.VideoCapture(str(REPO / "samples" / "synth_clip.mp4"))
    source = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        source.append(f)
    if not source:
        sys.exit("cannot read samples/synth_clip.mp4")
    h, w = source[0].shape[:2]
    for k in range(clips):
        wr = cv2.VideoWriter(str(folder / f"clip{k:02d}.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                             10.0, (w, h))
        for i in range(frames):
            wr.write(source[(k + i) % len(source)])
        wr.release()
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description="asgapp batch: Ray engine vs local engine")
    ap.add_argument("--in", dest="in_dir", type=Path, help="a folder of videos")
    ap.add_argument("--clips", type=int, default=8, help="generated recordings (no --in)")
    ap.add_argument("--frames", type=int, default=400, help="frames per generated recording")
    ap.add_argument("--model", type=Path, help="pose model (default: the shipped one)")
    ap.add_argument("--workers", type=int, default=2, help="local workers = Ray actors")
    ap.add_argument("--threads", type=int, default=1,
                    help="onnxruntime threads per model per worker, both engines")
    ap.add_argument("--det-size", type=int, default=640)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--address", help="a running Ray cluster (default: start a local Ray)")
    args = ap.parse_args()

    import ray
    from asgapp import batch
    from asgapp.cluster import RayExecutor
    from asgapp.runner import Options, resolve_model

    opts = Options(model=resolve_model(args.model), det_size=args.det_size,
                   threads=args.threads)
    with tempfile.TemporaryDirectory(prefix="bench_batch") as tmp:
        tmp_dir = Path(tmp)
        in_dir = args.in_dir
        if in_dir is None:
            in_dir = tmp_dir / "in"
            in_dir.mkdir()
            make_clips(in_dir, args.clips, args.frames)
        # One Ray session for every round (RayExecutor joins it rather than starting one).
        init = {"address": args.address} if args.address else {
            "num_cpus": max(args.workers * args.threads, os.cpu_count() or 1),
            "include_dashboard": False}
        ray.init(logging_level=logging.ERROR, log_to_driver=False, **init)
        fps: dict[str, list[float]] = {"local": [], "ray": []}
        first: dict[str, Path] = {}
        try:
            for r in range(args.rounds):
                order = ("local", "ray") if r % 2 == 0 else ("ray", "local")
                for engine in order:
                    out = tmp_dir / f"out_{engine}_{r}"
                    executor = RayExecutor(actors=args.workers) if engine == "ray" else None
                    s = batch.run(batch.prepare(in_dir, out), opts, args.workers,
                                  executor=executor)
                    if s.failures:
                        sys.exit(f"{engine}: {s.failures[0].name}: {s.failures[0].message}")
                    fps[engine].append(s.fps)
                    first.setdefault(engine, out)
                    print(f"round {r + 1} {engine:5s}: {s.frames} frames in {s.wall_s:6.1f} s"
                          f" = {s.fps:7.1f} FPS", flush=True)
                if r == 0:
                    same = all((first["ray"] / p.name).read_bytes() == p.read_bytes()
                               for p in first["local"].iterdir())
                    print(f"outputs identical: {same}", flush=True)
                    if not same:
                        sys.exit("the engines wrote different outputs")
        finally:
            ray.shutdown()
    local, remote = statistics.median(fps["local"]), statistics.median(fps["ray"])
    ratio = remote / local if local else 0.0
    print(f"median FPS: local {local:.1f} ({args.workers} workers), ray {remote:.1f} "
          f"({args.workers} actors); ratio {100 * ratio:.1f} % (bar {100 * BAR:.0f} %: "
          f"{'met' if ratio >= BAR else 'NOT met'})")


if __name__ == "__main__":
    main()
