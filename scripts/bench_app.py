"""Benchmark (not a test): asgapp end-to-end FPS and per-stage latency.

Input: ``--video PATH`` (the first ``--frames`` frames), else a 640x480 mp4v clip with one
face (scikit-image's public-domain astronaut photo, drifting across the frame), written to a
temporary folder. Model: ``--model PATH``, or a randomly initialised ASG-LDL ResNet-18
exported by asgexport at ``--input-size`` (weights do not change the speed). Runs the same
Pipeline as ``asgapp video`` with a CSV sink.

Usage:
    python scripts/bench_app.py [--model M.onnx] [--input-size 224] [--threads 2]
                                [--frames 300] [--configs 640x1,320x1,320x3,640x1r]
                                [--sessions threads=2,spin=0,opt=all threads=1,spin=1]
                                [--repeat 3] [--cores 2] [--[no-]flip-average] [--video V]
                                [--roi-size 160] [--roi-full-every 10]

Each config is ``DETSIZExEVERY[s][r]`` (detector long side, detect every Nth frame; ``s``
runs detection sequentially instead of one frame ahead in a thread; ``r`` adds ROI
detection, ``asgapp.roi``, which is sequential by nature). Each session variant is
comma-separated ``threads=T``, ``spin=0|1`` (``session.intra_op.allow_spinning``) and
``opt=disable|basic|extended|layout|all`` (graph optimisation level); the default is one
variant from ``--threads`` and ``--spinning``. Every (config, session) pair runs once per
round, the pairs interleaved, for ``--repeat`` rounds: a change in the machine's load then
hits every pair alike. The best and the median round of each pair are shown.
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


class First:
    """The first ``n`` frames of a source, with its fps; the source closes at the end (its
    decoding thread stops) however far it was read."""

    def __init__(self, source, n: int) -> None:
        self.source, self.n = source, n
        self.fps = getattr(source, "fps", 30.0)

    def __iter__(self):
        from itertools import islice

        try:
            yield from islice(self.source, self.n)
        finally:
            close = getattr(self.source, "close", None)
            if close is not None:
                close()


def parse_session(text: str, threads: int, spinning: bool) -> dict[str, object]:
    """``threads=2,spin=1,opt=extended`` -> session settings (missing keys: the defaults)."""
    out: dict[str, object] = {"threads": threads, "spin": spinning, "opt": "all"}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        if key == "threads":
            out["threads"] = int(value)
        elif key == "spin":
            out["spin"] = value not in ("0", "false", "no", "off")
        elif key == "opt":
            out["opt"] = value
        else:
            raise SystemExit(f"bench_app: unknown session key {key!r} in {text!r} "
                             "(threads, spin, opt)")
    return out


def session_name(v: dict[str, object]) -> str:
    return f"threads={v['threads']},spin={int(bool(v['spin']))},opt={v['opt']}"


def main() -> None:
    ap = argparse.ArgumentParser(description="asgapp end-to-end benchmark")
    ap.add_argument("--model", type=Path)
    ap.add_argument("--video", type=Path, help="a real video instead of the synthetic clip")
    ap.add_argument("--input-size", type=int, default=224)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--configs", default="640x1,320x1,320x3")
    ap.add_argument("--sessions", nargs="+", default=[""],
                    help="onnxruntime session variants, e.g. threads=1,spin=1,opt=extended")
    ap.add_argument("--repeat", type=int, default=1, help="Rounds over every pair.")
    ap.add_argument("--cores", type=int, default=2,
                    help="Pin the process to this many CPUs (0: no pinning).")
    ap.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                    help="Run each crop mirrored too, or not (default: the model's own "
                         "asgpose.flip_average, as asgapp).")
    ap.add_argument("--spinning", action="store_true",
                    help="Let onnxruntime threads busy-wait (its own default), in the "
                         "session variants that do not say.")
    ap.add_argument("--roi-size", type=int, default=None, help="ROI configs: region input")
    ap.add_argument("--roi-full-every", type=int, default=None,
                    help="ROI configs: a full-frame detection every N frames")
    args = ap.parse_args()

    if args.cores and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, cpus)

    from dataclasses import replace
    from functools import partial

    from asgapp.roi import RoiSettings
    from asgapp.runner import Options, build_parts, run
    from asgapp.sinks import CsvSink
    from asgapp.sources import open_source

    roi = RoiSettings()
    if args.roi_size is not None:
        roi = replace(roi, size=args.roi_size)
    if args.roi_full_every is not None:
        roi = replace(roi, full_every=args.roi_full_every)
    roi.check()
    sessions = [parse_session(t, args.threads, args.spinning) for t in args.sessions]

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        clip = args.video or make_clip(tmp / "clip.mp4", args.frames)
        model = args.model or make_model(tmp / "model.onnx", args.input_size)
        what = model.name if args.model else f"random ResNet-18 ASG-LDL at {args.input_size} px"
        flip = "model default" if args.flip_average is None else args.flip_average
        print(f"load average {os.getloadavg()[0]:.2f}; clip {clip.name}, {args.frames} frames; "
              f"model {what}; flip-average {flip}; ROI {roi}; "
              f"CPUs {len(os.sched_getaffinity(0))} of {os.cpu_count()}")
        pairs = []
        parts_cache: dict[tuple, tuple] = {}
        for cfg in args.configs.split(","):
            flags = cfg.lstrip("0123456789x")
            det_size, every = (int(v) for v in cfg[: len(cfg) - len(flags)].split("x"))
            for v in sessions:
                opts = Options(model=model, det_size=det_size, threads=int(v["threads"]),
                               every=every, detect_ahead="s" not in flags,
                               flip_average=args.flip_average, spinning=bool(v["spin"]),
                               opt_level=str(v["opt"]), roi=roi if "r" in flags else None)
                key = (det_size, session_name(v))
                if key not in parts_cache:
                    parts_cache[key] = build_parts(opts)
                pairs.append((cfg, v, opts, parts_cache[key], []))
        for _ in range(args.repeat):
            for _cfg, _v, opts, parts, runs in pairs:
                source = First(open_source(str(clip)), args.frames)
                c0 = time.process_time()
                stats = run(opts, parts, source, [partial(CsvSink, tmp / "poses.csv")])
                stats.cpu_ms = 1000 * (time.process_time() - c0) / max(stats.frames, 1)
                runs.append(stats)
        for cfg, v, _opts, _parts, runs in pairs:
            runs.sort(key=lambda st: st.fps)
            best, median = runs[-1], runs[len(runs) // 2]
            ms = best.stage_ms()
            mode = ("ROI " if "r" in cfg else "") + ("sequential" if "s" in cfg or "r" in cfg
                                                    else "detect-ahead")
            print(f"{cfg:8s} {session_name(v):32s} {mode:15s}: {best.fps:6.1f} FPS best, "
                  f"{median.fps:6.1f} median of {len(runs)}; CPU {best.cpu_ms:.1f} ms/frame; "
                  f"faces {best.faces}/{best.frames}; ms/frame "
                  + " ".join(f"{k} {v:.2f}" for k, v in ms.items()))


if __name__ == "__main__":
    main()
