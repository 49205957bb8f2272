"""C++ client speed next to the Python runtime's, on the same video and model.

    .venv/bin/python scripts/bench_cpp.py VIDEO --model MODEL.onnx [--threads 1 2]
        [--frames N] [--sizes 224 160 128] [--backends] [--roi] [--flip-batch]

Reports, per thread count: end-to-end FPS and per-stage ms/frame of ``asgapp video`` (in
process, onnxruntime) and of ``asgpose-cli video`` (``--times``), then the pose network alone:
onnxruntime vs cv::dnn (Debian OpenCV 4.6), per input size (``--sizes``: random ResNet-18 ASG
models exported by asgexport) and per cv::dnn backend/target (``--backends``). Needs a C++ build
(``scripts/build_cpp.sh``). Timings are wall-clock on a shared machine: run it when idle.

``--roi``: both pipelines with ROI detection (``--roi-detection``, default settings).
``--flip-batch``: the pose network with flip averaging in cv::dnn, the crop and its mirror in
one batch of 2 against two runs of 1, alternating three times (the model must pass the
load-time check for the batch to be used: ``flip_batched=1``).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
BUILD = Path(os.environ.get("ASGPOSE_CPP_BUILD", REPO / "cpp" / "build"))


def python_pipeline(video: Path, model: Path, threads: int, frames: int,
                    roi: bool = False) -> dict[str, float]:
    from asgapp import runner
    from asgapp.roi import RoiSettings
    from asgapp.sinks import CsvSink
    from asgapp.sources import open_source

    opts = runner.Options(model=model, threads=threads, roi=RoiSettings() if roi else None)
    parts = runner.build_parts(opts)
    src = open_source(str(video), prefetch=False)
    with tempfile.TemporaryDirectory() as tmp:
        stats = runner.run(opts, parts, _take(src, frames), [partial(CsvSink, Path(tmp) / "p.csv")])
    out = {"fps": stats.fps}
    out.update({f"{k}_ms": v for k, v in stats.stage_ms().items()})
    return out


def _take(src, n: int):
    for i, f in enumerate(src):
        if n and i >= n:
            break
        yield f


def cpp_pipeline(video: Path, model: Path, threads: int, frames: int,
                 roi: bool = False) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        times = Path(tmp) / "t.csv"
        t0 = time.perf_counter()
        subprocess.run([str(BUILD / "asgpose-cli"), "video", str(video), "--out",
                        str(Path(tmp) / "c.csv"), "--model", str(model), "--threads",
                        str(threads), "--times", str(times), "-q",
                        *(["--roi-detection"] if roi else [])], check=True)
        wall = time.perf_counter() - t0
        with open(times) as fh:
            rows = list(csv.DictReader(fh))
    if frames:
        rows = rows[:frames]
    cols = [c for c in rows[0] if c.endswith("_ms")]
    out = {c: float(np.mean([float(r[c]) for r in rows])) for c in cols}
    per_frame = sum(out.values())
    out["fps"] = 1000.0 / per_frame if per_frame > 0 else 0.0
    out["wall_fps_incl_load"] = len(rows) / wall
    return out


def ort_model_ms(model: Path, threads: int, runs: int = 30) -> tuple[float, float]:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    s = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
    size = s.get_inputs()[0].shape[2]
    x = np.random.default_rng(0).normal(size=(1, 3, size, size)).astype(np.float32)
    for _ in range(3):
        s.run(["matrix"], {"input": x})
    ms = []
    for _ in range(runs):
        t0 = time.perf_counter()
        s.run(["matrix"], {"input": x})
        ms.append(1000 * (time.perf_counter() - t0))
    return float(np.min(ms)), float(np.median(ms))


def cv_model_ms(model: Path, threads: int, backend: int = -1, target: int = -1,
                runs: int = 30, extra: tuple[str, ...] = ()) -> tuple[float, float] | None:
    kv = cv_model_run(model, threads, backend, target, runs, extra)
    return None if kv is None else (float(kv["min_ms"]), float(kv["median_ms"]))


def cv_model_run(model: Path, threads: int, backend: int = -1, target: int = -1,
                 runs: int = 30, extra: tuple[str, ...] = ()) -> dict[str, str] | None:
    r = subprocess.run([str(BUILD / "tests" / "asgpose_bench_model"), str(model), "--runs",
                        str(runs), "--threads", str(threads), "--backend", str(backend),
                        "--target", str(target), *extra], capture_output=True, text=True)
    if r.returncode != 0:
        return None
    return dict(t.split("=") for t in r.stdout.split())


def export_random(size: int, out: Path) -> Path:
    import torch
    from asgexport.onnx_export import export_onnx

    from asgpose.models import create_model

    torch.manual_seed(0)
    m = create_model("asg", backbone="resnet18", input_size=size, pretrained=None)
    return export_onnx(m, out)


def _versus(model: Path, threads: int) -> str:
    o, c = ort_model_ms(model, threads), cv_model_ms(model, threads)
    if c is None:
        return f"threads={threads}: cv::dnn cannot run {model}"
    return (f"threads={threads}: onnxruntime {o[0]:.1f} / {o[1]:.1f} ms, cv::dnn {c[0]:.1f} / "
            f"{c[1]:.1f} ms, ratio of mins {c[0] / o[0]:.2f}")


def fmt(d: dict[str, float]) -> str:
    return " ".join(f"{k}={v:.1f}" for k, v in d.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("video", type=Path)
    ap.add_argument("--model", type=Path, help="pose model (default: random ResNet-18 at 224)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--frames", type=int, default=0, help="Python: stop after N frames")
    ap.add_argument("--sizes", type=int, nargs="*", default=[],
                    help="also time the network alone at these input sizes")
    ap.add_argument("--backends", action="store_true",
                    help="time every cv::dnn backend/target Debian's OpenCV offers")
    ap.add_argument("--roi", action="store_true", help="both pipelines with ROI detection")
    ap.add_argument("--flip-batch", action="store_true",
                    help="cv::dnn flip averaging: one batch of 2 against two runs of 1")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_cpp_"))
    model = a.model or export_random(224, tmp / "asg224.onnx")
    print(f"video {a.video}  model {model}  C++ build {BUILD}")
    for t in a.threads:
        py = python_pipeline(a.video, model, t, a.frames, a.roi)
        cc = cpp_pipeline(a.video, model, t, a.frames, a.roi)
        print(f"threads={t} python: {fmt(py)}")
        print(f"threads={t} c++   : {fmt(cc)}")
        print(f"threads={t} FPS ratio python/c++ = {py['fps'] / cc['fps']:.2f}")
    print("network alone, min / median of 30 runs (min is the least disturbed by other load):")
    for t in a.threads:
        print(f"  {_versus(model, t)}")
    if a.backends:
        r = subprocess.run([str(BUILD / "tests" / "asgpose_bench_model"), "--list"],
                           capture_output=True, text=True, check=True)
        for line in r.stdout.splitlines():
            if line.startswith("backend="):
                kv = dict(x.split("=") for x in line.split())
                ms = cv_model_ms(model, a.threads[-1], int(kv["backend"]), int(kv["target"]))
                print(f"  cv::dnn {line}: " + ("fails" if ms is None else
                                                f"{ms[0]:.1f} / {ms[1]:.1f} ms"))
    if a.flip_batch:
        print("flip averaging in cv::dnn, min / median ms of 30 runs, alternating:")
        for t in a.threads:
            for _ in range(3):
                for batch in ("1", "0"):
                    kv = cv_model_run(model, t, extra=("--flip", "1", "--flip-batch", batch))
                    print(f"  threads={t} " + ("fails" if kv is None else
                          f"flip_batched={kv['flip_batched']}: {float(kv['min_ms']):.2f} / "
                          f"{float(kv['median_ms']):.2f} ms"))
    for s in a.sizes:
        m = export_random(s, tmp / f"asg{s}.onnx")
        for t in a.threads:
            print(f"  input {s}px {_versus(m, t)}")


if __name__ == "__main__":
    main()
