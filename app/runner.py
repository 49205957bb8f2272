"""Builds the parts from command-line options and runs them (used by the CLI and batch)."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import AppError, ExitCode

NO_MODEL_MESSAGE = "the default model is missing from this installation; pass --model PATH"


@dataclass
class Options:
    model: Path
    det_size: int = 640
    threads: int = 0
    max_faces: int = 0
    smooth: bool = False
    every: int = 1
    #: Average each face's pose with its mirrored crop's (PoseEstimator.flip_average);
    #: None: the model's own default (asgpose.flip_average).
    flip_average: bool | None = None
    min_face: float = 16.0
    score_threshold: float = 0.6
    #: Detector in its own thread, one frame ahead (same results, better use of 2+ cores).
    detect_ahead: bool = True


def resolve_model(model: str | Path | None) -> Path:
    """The ``--model`` path, else the shipped default; NO_MODEL when neither exists."""
    from .estimator import default_model_path

    if model is not None:
        p = Path(model)
        if not p.exists():
            raise AppError(ExitCode.MODEL_INVALID, f"model not found: {p}")
        if not p.is_file() or not os.access(p, os.R_OK):
            raise AppError(ExitCode.MODEL_INVALID, f"model not readable: {p}")
        return p
    p = default_model_path()
    if not p.is_file():
        raise AppError(ExitCode.NO_MODEL, NO_MODEL_MESSAGE)
    return p


def build_parts(opts: Options):
    """(detector, estimator) sessions; the slow part, shared by the files of one worker."""
    from .detector import YuNet
    from .estimator import PoseEstimator

    estimator = PoseEstimator(opts.model, threads=opts.threads, flip_average=opts.flip_average)
    detector = YuNet(det_size=opts.det_size, threads=opts.threads, min_face=opts.min_face,
                     score_threshold=opts.score_threshold)
    return detector, estimator


def make_pipeline(opts: Options, parts, sinks, fps: float, keep_partial: bool = True):
    from .pipeline import Pipeline
    from .smoothing import TrackSmoother
    from .tracker import IoUTracker

    detector, estimator = parts
    return Pipeline(detector, estimator, IoUTracker(),
                    TrackSmoother(fps=fps) if opts.smooth else None, sinks,
                    max_faces=opts.max_faces, detect_every=opts.every,
                    keep_partial=keep_partial, detect_ahead=opts.detect_ahead)


def run_video_to_csv(opts: Options, parts, src_path: Path, out_csv: Path,
                     keep_partial: bool = True,
                     before_commit: Callable[[], None] | None = None):
    """One video file -> one CSV. Returns the pipeline's Stats.

    ``before_commit``: :class:`asgapp.sinks.CsvSink`'s last check before the rename.
    """
    from .sinks import CsvSink, check_outputs
    from .sources import open_source

    source = open_source(str(src_path))
    check_outputs(source.input_files, [out_csv])
    sink = CsvSink(out_csv, before_commit=before_commit)
    try:
        pipe = make_pipeline(opts, parts, [sink], getattr(source, "fps", 30.0), keep_partial)
        return pipe.run(source)
    except BaseException:
        # Also covers a signal between opening the sink and the pipeline's own handling;
        # a no-op when the pipeline already committed or removed the file.
        if not keep_partial:
            sink.abort()
        raise
