"""Builds the parts from command-line options and runs them (used by the CLI and batch).

:func:`run` is the one owner of the sinks' outcome: every command goes through it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from . import interrupts
from .camera import DEFAULT_FOV_DEG
from .detector import DET_SIZE, MIN_FACE, SCORE_THRESHOLD
from .errors import AppError, ExitCode
from .ortsession import DEFAULT_OPT_LEVEL

if TYPE_CHECKING:
    from .detector import YuNet
    from .estimator import PoseEstimator
    from .pipeline import Pipeline, Stats
    from .results import FrameResult
    from .roi import RoiSettings
    from .sinks import Sink

    Parts = tuple[YuNet, PoseEstimator]

NO_MODEL_MESSAGE = "the default model is missing from this installation; pass --model PATH"


@dataclass
class Options:
    model: Path
    det_size: int = DET_SIZE
    threads: int = 0
    max_faces: int = 0
    smooth: bool = False
    every: int = 1
    #: Average each face's pose with its mirrored crop's (PoseEstimator.flip_average);
    #: None: the model's own default (asgpose.flip_average).
    flip_average: bool | None = None
    min_face: float = MIN_FACE
    score_threshold: float = SCORE_THRESHOLD
    #: Detector in its own thread, one frame ahead (same results, better use of 2+ cores).
    detect_ahead: bool = True
    #: onnxruntime execution providers, comma-separated (``ortsession.resolve_providers``);
    #: None: the CPU.
    provider: str | None = None
    #: Focal length of the camera in pixels for the head position; None: from ``fov_deg``.
    focal_px: float | None = None
    #: Horizontal field of view assumed when ``focal_px`` is None (``asgapp.camera``).
    fov_deg: float = DEFAULT_FOV_DEG
    #: Detection on a budget (``asgapp.roi``): regions around the tracked faces between
    #: full-frame detections; None: the full frame on every detection frame. The CLI turns it
    #: on by default (``--no-roi-detection``: off), since ``scripts/check_roi_detection.py``
    #: showed it keeps the full detector's faces on every shared video; the API keeps it
    #: off unless asked for (``roi=True``), so a program's results do not change under it.
    roi: RoiSettings | None = None
    #: onnxruntime threads busy-wait between ops (``session.intra_op.allow_spinning``);
    #: None: ``ortsession.ALLOW_SPINNING`` (off).
    spinning: bool | None = None
    #: onnxruntime graph optimisation level (``ortsession.OPT_LEVELS``).
    opt_level: str = DEFAULT_OPT_LEVEL


#: ``--precision`` values: which of the shipped files runs when ``--model`` is not given.
PRECISIONS = ("auto", "fp32", "int8")


def resolve_model(model: str | Path | None, precision: str = "auto",
                  provider: str | None = None) -> Path:
    """The ``--model`` path, else the shipped default; NO_MODEL when neither exists.

    ``precision`` picks the shipped file: ``fp32``; ``int8`` (its int8 copy, onnxruntime on
    the CPU; within 0.01° of fp32 yaw MAE on aflw-yaw-val, 0.25° median per face on video,
    pose 4.5 against 5.7 ms per frame: docs/EXPERIMENTS.md "Session 12"); ``auto`` (the
    default): int8 when it is shipped, the provider is the CPU and the CPU has an int8 dot
    product (``ortsession.cpu_has_int8_dot``), else fp32. With ``--model`` the file given
    runs as it is, and a precision other than ``auto`` is a usage error.
    """
    from .estimator import default_model_path
    from .ortsession import cpu_has_int8_dot, resolve_providers

    if precision not in PRECISIONS:
        raise AppError(ExitCode.USAGE, f"precision must be one of {', '.join(PRECISIONS)}, "
                                       f"not {precision!r}")
    if model is not None:
        if precision != "auto":
            raise AppError(ExitCode.USAGE, "--precision chooses between the shipped files; "
                                           "with --model the file given runs as it is")
        p = Path(model)
        if not p.exists():
            raise AppError(ExitCode.MODEL_INVALID, f"model not found: {p}")
        if not p.is_file() or not os.access(p, os.R_OK):
            raise AppError(ExitCode.MODEL_INVALID, f"model not readable: {p}")
        return p
    int8 = default_model_path(int8=True)
    if precision == "int8":
        if not int8.is_file():
            raise AppError(ExitCode.NO_MODEL, "the int8 model is missing from this "
                                              "installation; use --precision fp32")
        return int8
    if precision == "auto" and int8.is_file() and cpu_has_int8_dot() and \
            resolve_providers(provider) == ["CPUExecutionProvider"]:
        return int8
    p = default_model_path()
    if not p.is_file():
        raise AppError(ExitCode.NO_MODEL, NO_MODEL_MESSAGE)
    return p


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity, which containers narrow), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def session_threads(threads: int, detect_ahead: bool) -> int:
    """Intra-op threads of each onnxruntime session for ``--threads``: as given when > 0.

    0 with detection ahead (the CLI's default): half the usable cores each, at least 1.
    Detection and pose then run at once, and two sessions that each take every core contend
    for them: on 2 cores, 1 thread each ran the Pexels clip at 167 FPS against 155-158 with
    onnxruntime's default (``asgapp video``'s summary, AMD EPYC; docs/EXPERIMENTS.md
    "Session 12"). 0 otherwise: onnxruntime's default (every physical core).
    """
    if threads > 0 or not detect_ahead:
        return threads
    return max(1, usable_cpus() // 2)


def build_parts(opts: Options) -> Parts:
    """(detector, estimator) sessions; the slow part, shared by the files of one worker."""
    from .detector import YuNet
    from .estimator import PoseEstimator

    threads = session_threads(opts.threads, opts.detect_ahead)
    estimator = PoseEstimator(opts.model, threads=threads, flip_average=opts.flip_average,
                              providers=opts.provider, spinning=opts.spinning,
                              optimization=opts.opt_level)
    detector = YuNet(det_size=opts.det_size, threads=threads, min_face=opts.min_face,
                     score_threshold=opts.score_threshold, providers=opts.provider,
                     spinning=opts.spinning, optimization=opts.opt_level)
    return detector, estimator


def make_pipeline(opts: Options, parts: Parts, sinks: list[Sink], fps: float) -> Pipeline:
    from .pipeline import Pipeline
    from .smoothing import TrackSmoother
    from .tracker import IoUTracker

    detector, estimator = parts
    return Pipeline(detector, estimator, IoUTracker(),
                    TrackSmoother(fps=fps) if opts.smooth else None, sinks,
                    max_faces=opts.max_faces, detect_every=opts.every,
                    detect_ahead=opts.detect_ahead, focal_px=opts.focal_px,
                    fov_deg=opts.fov_deg, roi=opts.roi)


def _enter_uninterrupted(stack: ExitStack, open_sink: Callable[[], Sink]) -> Sink:
    """Open a sink and hand it to ``stack`` with the stop signals held back in between: a
    signal landing after the sink made its temporary file but before the stack owned it would
    leave that file behind (seen with a batch worker whose parent was killed). A held signal
    is raised as soon as the sink is owned, which then discards it."""
    with interrupts.held():
        return stack.enter_context(open_sink())


def run(opts: Options, parts: Parts, source: Iterable, sinks: Iterable[Callable[[], Sink]],
        on_frame: Callable[[FrameResult], None] | None = None) -> Stats:
    """Run ``source`` into the sinks that the ``sinks`` callables open, in order. Returns the
    pipeline's Stats.

    One ExitStack owns the sinks (:class:`asgapp.sinks.Sink` context managers): a clean end
    commits them (the last opened first); an error, including a sink that fails to open or
    to commit, discards the rest; an interruption commits those opened with ``partial=True``.
    Callables rather than sinks, so that a sink is owned from the moment it exists.
    """
    with ExitStack() as stack:
        opened = [_enter_uninterrupted(stack, open_sink) for open_sink in sinks]
        return make_pipeline(opts, parts, opened, source_fps(source)).run(source, on_frame)


def source_fps(source: Iterable) -> float:
    """The frame rate a source declares (live sources and image lists may not)."""
    from .sources import FALLBACK_FPS

    return getattr(source, "fps", FALLBACK_FPS)
