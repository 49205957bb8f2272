"""Benchmark (not a test): asgapp end-to-end FPS and per-stage latency.

Input: a 640x480 mp4v clip with one face (scikit-image's public-domain astronaut photo,
drifting across the frame), written to a temporary folder. Model: ``--model PATH``, or a
randomly initialised ASG-LDL ResNet-18 exported by asgexport at ``--input-size`` (weights
do not change the speed). Runs the same Pipeline as ``asgapp video`` with a CSV sink.

Usage:
    python scripts/bench_app.py [--model M.onnx] [--input-size 224] [--threads 2]
                                [--frames 300] [--configs 640x1,320x1,320x3] [--cores 2]
                                [--[no-]flip-average]

Each config is ``DETSIZExEVERY[s]`` (detector long side, detect every Nth frame; a trailing
``s`` runs detection sequentially instead of one frame ahead in a thread).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def make_clip(path: Path, frames: int) -> Path:
    from skimage import data

    face = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)
    face = cv2.resize(face, (320, 320), interpolation=cv2.INTER_AREA)
    bg = np.full((480, 640, 3), 90, np.uint8)
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    for k in range(frames):
        img = bg.copy()
        x = int(160 + 120 * np.sin(k / 40))
        y = int(80 + 40 * np.cos(k / 55))
        img[y:y + 320, x:x + 320] = face
        wr.write(img)
    wr.release()
    return path


def make_model(path: Path, input_size: int) -> Path:
    import torch
    from asgexport.onnx_export import export_onnx

    from asgpose.models import create_model

    torch.manual_seed(0)
    model = create_model("asg", backbone="resnet18", input_size=input_size, pretrained=None)
    return export_onnx(model, path)


def main() -> None:
    ap = argparse.ArgumentParser(description="asgapp end-to-end benchmark")
    ap.add_argument("--model", type=Path)
    ap.add_argument("--input-size", type=int, default=224)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--configs", default="640x1,320x1,320x3")
    ap.add_argument("--repeat", type=int, default=1, help="Runs per config; the best is shown.")
    ap.add_argument("--cores", type=int, default=2,
                    help="Pin the process to this many CPUs (0: no pinning).")
    ap.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                    help="Run each crop mirrored too, or not (default: the model's own "
                         "asgpose.flip_average, as asgapp).")
    ap.add_argument("--spinning", action="store_true",
                    help="Let onnxruntime threads busy-wait (its own default).")
    args = ap.parse_args()

    if args.cores and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, cpus)
    import asgapp.ortsession

    asgapp.ortsession.ALLOW_SPINNING = args.spinning

    from functools import partial

    from asgapp.runner import Options, build_parts, run
    from asgapp.sinks import CsvSink
    from asgapp.sources import open_source

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        clip = make_clip(tmp / "clip.mp4", args.frames)
        model = args.model or make_model(tmp / "model.onnx", args.input_size)
        what = model.name if args.model else f"random ResNet-18 ASG-LDL at {args.input_size} px"
        flip = "model default" if args.flip_average is None else args.flip_average
        print(f"load average {os.getloadavg()[0]:.2f}; clip 640x480, {args.frames} frames; "
              f"model {what}; threads {args.threads}; spinning {args.spinning}; "
              f"flip-average {flip}; "
              f"CPUs {len(os.sched_getaffinity(0))} of {os.cpu_count()}")
        for cfg in args.configs.split(","):
            seq = cfg.endswith("s")
            det_size, every = (int(v) for v in cfg.rstrip("s").split("x"))
            opts = Options(model=model, det_size=det_size, threads=args.threads, every=every,
                           detect_ahead=not seq, flip_average=args.flip_average)
            parts = build_parts(opts)
            best = None
            for _ in range(args.repeat):
                source = open_source(str(clip))
                c0 = time.process_time()
                stats = run(opts, parts, source, [partial(CsvSink, tmp / "poses.csv")])
                stats.cpu_ms = 1000 * (time.process_time() - c0) / max(stats.frames, 1)
                if best is None or stats.fps > best.fps:
                    best = stats
            ms = best.stage_ms()
            mode = "sequential" if seq else "detect-ahead"
            print(f"det {det_size:4d} every {every} {mode:12s}: {best.fps:6.1f} FPS end to end; "
                  f"CPU {best.cpu_ms:.1f} ms/frame; faces {best.faces}/{best.frames}; ms/frame "
                  + " ".join(f"{k} {v:.2f}" for k, v in ms.items()))


if __name__ == "__main__":
    main()
