"""The ``asgapp`` command line: video, webcam, batch, image, plot.

Every failure a user can cause ends as one line on stderr and a distinct exit code
(:mod:`asgapp.errors`); Ctrl-C / SIGTERM keep the finished frames (exit 130 / 143).
"""

from __future__ import annotations

import os

# Before OpenCV opens anything: its FFmpeg and logging noise would break one-line errors.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")

import functools  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from enum import StrEnum  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Annotated, Any  # noqa: E402

import typer  # noqa: E402
from typer.core import TyperGroup  # noqa: E402

from . import interrupts  # noqa: E402
from .camera import DEFAULT_FOV_DEG  # noqa: E402
from .detector import DET_SIZE  # noqa: E402
from .errors import EXIT_CODE_HELP, AppError, ExitCode, Interrupted, StdoutClosed  # noqa: E402
from .ortsession import DEFAULT_OPT_LEVEL  # noqa: E402
from .roi import (  # noqa: E402
    ROI_CROWD_HOLD,
    ROI_FULL_EVERY,
    ROI_MAX_TRACKS,
    ROI_MIN_SCORE,
    ROI_SCALE,
    ROI_SIZE,
)
from .sinks import TableFormat  # noqa: E402

# click's base exception, from click or from the copy newer typer releases vendor.
_ClickException = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class _OneLineUsageErrors(TyperGroup):
    """Command-line errors (bad option values, missing arguments) as one line and exit 2,
    like every other error, instead of click's multi-line usage box."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _ClickException as e:
            if type(e).__name__ == "NoArgsIsHelpError":
                # Bare `asgapp`: the help (printed already when typer renders it with rich).
                if e.format_message().strip():
                    _say(e.format_message())
            else:
                _say(f"asgapp: error: {' '.join(e.format_message().split())} "
                     f"(see asgapp --help)")
            sys.exit(e.exit_code)
        except typer.Abort:
            _say("asgapp: error: aborted")
            sys.exit(int(ExitCode.INTERNAL))
        sys.exit(rv if isinstance(rv, int) else 0)


# The help must stand on its own: an installed wheel has no docs/ folder to point to.
app = typer.Typer(cls=_OneLineUsageErrors, add_completion=False, no_args_is_help=True,
                  pretty_exceptions_enable=False,
                  help="Real-time head pose from video, camera, streams and images "
                       "(asgpose ONNX models; no torch). Also a Python API: "
                       "asgapp.estimate(image), asgapp.open_video(path).",
                  epilog="Exit codes: " + "; ".join(f"{int(c)} {text}"
                                                    for c, text in EXIT_CODE_HELP.items()))


def _print_version(value: bool) -> None:
    if value:
        import asgapp

        print(f"asgapp {asgapp.__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: Annotated[bool, typer.Option(
        "--version", callback=_print_version, is_eager=True,
        help="Print the version and exit.")] = False) -> None:
    """Real-time head pose from video, camera, streams and images (asgpose ONNX models; no
    torch). Also a Python API: asgapp.estimate(image), asgapp.open_video(path)."""


def handled(fn):
    """One-line errors and exit codes instead of tracebacks; SIGINT/SIGTERM -> Interrupted."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        old = interrupts.install()
        try:
            fn(*args, **kwargs)
        except AppError as e:
            _say(f"asgapp: error: {e.message}")
            raise typer.Exit(int(e.code)) from None
        except (StdoutClosed, BrokenPipeError):
            # `asgapp video V | head`: the reader has what it wanted; end quietly, as a tool
            # that SIGPIPE stops does (the sink already detached stdout).
            from .sinks import discard_stream

            discard_stream(sys.stdout)
            raise typer.Exit(int(ExitCode.BROKEN_PIPE)) from None
        except (Interrupted, KeyboardInterrupt) as e:
            signum = getattr(e, "signum", signal.SIGINT)
            _say(f"asgapp: interrupted (signal {signum}); finished output was kept")
            code = ExitCode.TERMINATED if signum == signal.SIGTERM else ExitCode.INTERRUPTED
            raise typer.Exit(int(code)) from None
        except (typer.Exit, typer.Abort):
            raise
        except Exception as e:  # noqa: BLE001 - a bug still gets one line, not a traceback
            msg = " ".join(f"{type(e).__name__}: {e}".split())
            _say(f"asgapp: internal error: {msg} (set ASGAPP_DEBUG=1 for a traceback)")
            if os.environ.get("ASGAPP_DEBUG"):
                raise
            raise typer.Exit(int(ExitCode.INTERNAL)) from None
        finally:
            interrupts.restore(old)

    return wrapper


# readable=False on every path: the runtime checks them itself, with its own exit codes
# (typer's check would answer a usage error, 2, with a multi-line box).
ModelOpt = Annotated[Path | None, typer.Option(
    "--model", readable=False,
    help="Pose model (.onnx from asgexport). Default: the shipped model.")]
MaxFacesOpt = Annotated[int, typer.Option(
    "--max-faces", min=0, help="Keep at most K faces per frame, best detector score first "
                               "(0: all).")]
SmoothOpt = Annotated[bool, typer.Option(
    "--smooth/--no-smooth", help="One-Euro smoothing of each face's rotation over time.")]
EveryOpt = Annotated[int, typer.Option(
    "--every", min=1, help="Run the face detector on every Nth frame; frames between reuse "
                           "the tracked boxes (pose still runs on every frame).")]
DetSizeOpt = Annotated[int, typer.Option(
    "--det-size", min=32, help="Long side of the detector input in pixels (smaller: faster, "
                               "misses small faces).")]
FlipOpt = Annotated[bool | None, typer.Option(
    "--flip-average/--no-flip-average",
    help="Also run each face mirrored and average the two poses: more pose-model time, a "
         "little more accurate. Default: the model's asgpose.flip_average metadata (on for "
         "the shipped model).", show_default=False)]
ThreadsOpt = Annotated[int, typer.Option(
    "--threads", min=0, help="onnxruntime threads per model (0: half the usable cores each, "
                             "at least 1: detection and pose run at once).")]
ProgressOpt = Annotated[bool | None, typer.Option(
    "--progress/--no-progress", help="Progress bar (default: when stderr is a terminal).")]
AnnotateOpt = Annotated[Path | None, typer.Option(
    "--annotate", readable=False,
    help="Also write an annotated video: .mp4/.mov (H.264 where this OpenCV can write it, "
         "else MPEG-4 Part 2), .webm (VP9: plays in browsers), .avi/.mkv (MJPG).")]
ProviderOpt = Annotated[str | None, typer.Option(
    "--provider", "--providers",
    help="onnxruntime execution providers, comma-separated, in order of preference: cpu, "
         "cuda, tensorrt, openvino, coreml, directml, ... or a full name "
         "(CUDAExecutionProvider). Default: cpu.")]
FocalOpt = Annotated[float | None, typer.Option(
    "--focal-px", min=1e-6, help="The camera's focal length in pixels, for the head "
                                 "position columns (default: from --fov).")]
FovOpt = Annotated[float, typer.Option(
    "--fov", min=1.0, max=179.0, help="The camera's horizontal field of view in degrees, "
                                      "when --focal-px is not given.")]
RoiOpt = Annotated[bool, typer.Option(
    "--roi-detection/--no-roi-detection",
    help="Detection on a budget: between full-frame detections, find a tracked face again "
         "in a small region around it (on by default, for scenes of --roi-max-tracks faces; "
         "new faces are found by the full-frame detections, at least every "
         "--roi-full-every frames).")]
RoiSizeOpt = Annotated[int, typer.Option(
    "--roi-size", min=32, help="Side in pixels of the detector input for one region (a "
                               "multiple of 32).")]
RoiScaleOpt = Annotated[float, typer.Option(
    "--roi-scale", min=1.0, max=16.0, help="Region side / the tracked box's long side.")]
RoiFullEveryOpt = Annotated[int, typer.Option(
    "--roi-full-every", min=1, help="With --roi-detection: a full-frame detection at least "
                                    "every N frames (new faces wait up to that long).")]
RoiMinScoreOpt = Annotated[float, typer.Option(
    "--roi-min-score", min=0.0, max=1.0,
    help="With --roi-detection: a face found again with a lower detector score (or not "
         "found) makes that frame a full-frame detection.")]
RoiMaxTracksOpt = Annotated[int, typer.Option(
    "--roi-max-tracks", min=1,
    help="With --roi-detection: regions only while at most N faces are tracked.")]
RoiCrowdHoldOpt = Annotated[int, typer.Option(
    "--roi-crowd-hold", min=0,
    help="With --roi-detection: full-frame detections only, for N frames after one that "
         "found more than --roi-max-tracks faces.")]
OptLevelOpt = Annotated[str, typer.Option(
    "--ort-opt-level", help="onnxruntime graph optimisation level: disable, basic, "
                            "extended, layout, all.")]
SpinningOpt = Annotated[bool, typer.Option(
    "--spinning/--no-spinning", help="Let onnxruntime's threads busy-wait between operators "
                                     "(session.intra_op.allow_spinning): less latency on "
                                     "idle cores, stolen cores on busy ones.")]
OutCsvOpt = Annotated[Path | None, typer.Option(
    "--out", "-o", readable=False, help="Poses CSV (default: stdout).")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No summary line.")]
FormatOpt = Annotated[TableFormat | None, typer.Option(
    "--format", help="Poses table format: csv, or parquet (the same columns and values; "
                     "needs pyarrow: pip install 'asgpose[parquet]'). Default: parquet for "
                     "an output ending in .parquet, else csv.", show_default=False)]


class Precision(StrEnum):
    """Which shipped pose model runs when ``--model`` is not given (``runner.resolve_model``)."""

    auto = "auto"
    fp32 = "fp32"
    int8 = "int8"


PrecisionOpt = Annotated[Precision, typer.Option(
    "--precision", help="The shipped pose model to run: int8 (onnxruntime on the CPU), fp32, "
                        "or auto: int8 on CPUs with an int8 dot product (VNNI, AMX), else "
                        "fp32. Not with --model.")]


class Engine(StrEnum):
    """Where ``asgapp batch`` runs its files."""

    local = "local"
    ray = "ray"


def _options(model, det_size=DET_SIZE, threads=0, max_faces=0, smooth=False, every=1,
             flip_average=None, provider=None, focal_px=None, fov_deg=DEFAULT_FOV_DEG,
             **tuning: Any):
    """``runner.Options``; ``tuning``: :func:`_tuning`'s fields (ROI detection, session
    options)."""
    from .ortsession import opt_level, resolve_providers
    from .runner import Options, resolve_model

    # An unavailable provider or optimisation level is a command-line error: say so before
    # opening anything.
    resolve_providers(provider)
    opt_level(tuning.get("opt_level"))
    precision = str(tuning.pop("precision", Precision.auto))
    return Options(model=resolve_model(model, precision, provider), det_size=det_size,
                   threads=threads,
                   max_faces=max_faces, smooth=smooth, every=every, flip_average=flip_average,
                   provider=provider, focal_px=focal_px, fov_deg=fov_deg, **tuning)


def _tuning(opt_level: str, spinning: bool, roi: bool = False, roi_size: int = ROI_SIZE,
            roi_scale: float = ROI_SCALE, roi_full_every: int = ROI_FULL_EVERY,
            roi_min_score: float = ROI_MIN_SCORE, roi_max_tracks: int = ROI_MAX_TRACKS,
            roi_crowd_hold: int = ROI_CROWD_HOLD, precision: Precision = Precision.auto
            ) -> dict[str, Any]:
    """The speed options -> ``runner.Options`` fields. The ROI values are checked even with
    ROI detection off: a bad value is an error, not something silently ignored."""
    from .roi import RoiSettings

    settings = RoiSettings(roi_size, roi_scale, roi_full_every, roi_min_score, roi_max_tracks,
                           roi_crowd_hold).check()
    return {"opt_level": opt_level, "spinning": spinning, "roi": settings if roi else None,
            "precision": precision}


class _Progress:
    """A progress bar on stderr (rich, which typer brings), or nothing."""

    def __init__(self, total: int, enabled: bool | None, unit: str) -> None:
        if enabled is None:
            enabled = sys.stderr.isatty()
        self._bar = None
        if enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn(f"{unit}s"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), TimeRemainingColumn(),
                                 console=Console(stderr=True), transient=True)
            self._task = self._bar.add_task(unit, total=total or None)

    def __enter__(self) -> _Progress:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, n)


def _progress(total: int, enabled: bool | None, unit: str = "frame") -> _Progress:
    return _Progress(total, enabled, unit)


def _run_stream(source_spec, out: Path | None, annotate: Path | None, model, max_faces: int,
                smooth: bool, every: int, det_size: int, threads: int, progress: bool | None,
                quiet: bool, flip_average: bool | None = None, provider: str | None = None,
                focal_px: float | None = None, fov_deg: float = DEFAULT_FOV_DEG,
                tuning: dict[str, Any] | None = None, fmt: TableFormat | None = None) -> None:
    from . import runner
    from .annotate import AnnotatedVideoSink
    from .sinks import StdoutSink, check_outputs, require_pyarrow, table_format_of, table_sink
    from .sources import open_source

    fmt = table_format_of(out, fmt)
    if fmt is TableFormat.parquet:
        if out is None:
            raise AppError(ExitCode.USAGE, "--format parquet needs --out FILE (only CSV "
                                           "goes to stdout)")
        require_pyarrow()
    opts = _options(model, det_size, threads, max_faces, smooth, every, flip_average, provider,
                    focal_px, fov_deg, **(tuning or {}))
    source = open_source(source_spec)
    check_outputs(source.input_files, [out, annotate])
    parts = runner.build_parts(opts)
    # partial=True: Ctrl-C / SIGTERM / a closed stdout keep the finished frames.
    sinks = [functools.partial(table_sink(fmt), out, partial=True) if out is not None
             else StdoutSink]
    video_sinks: list[AnnotatedVideoSink] = []
    if annotate is not None:
        def open_video_sink() -> AnnotatedVideoSink:
            sink = AnnotatedVideoSink(annotate, runner.source_fps(source), partial=True)
            video_sinks.append(sink)
            return sink

        sinks.append(open_video_sink)
    with _progress(len(source) if hasattr(source, "__len__") else 0, progress) as bar:
        stats = runner.run(opts, parts, source, sinks, on_frame=lambda _r: bar.update(1))
    if not quiet:
        where = f" -> {out}" if out is not None else ""
        for v in video_sinks:
            where += f", {v.path} ({v.codec})"
        _say(f"asgapp: {stats.summary()}{where}")


@app.command()
@handled
def video(
    source: Annotated[str, typer.Argument(
        help="Video file, folder of recordings (played in name order), or rtsp:// / http:// "
             "URL.")],
    out: OutCsvOpt = None,
    annotate: AnnotateOpt = None,
    model: ModelOpt = None,
    max_faces: MaxFacesOpt = 0,
    smooth: SmoothOpt = False,
    every: EveryOpt = 1,
    det_size: DetSizeOpt = DET_SIZE,
    threads: ThreadsOpt = 0,
    flip_average: FlipOpt = None,
    provider: ProviderOpt = None,
    focal_px: FocalOpt = None,
    fov: FovOpt = DEFAULT_FOV_DEG,
    roi: RoiOpt = True,
    roi_size: RoiSizeOpt = ROI_SIZE,
    roi_scale: RoiScaleOpt = ROI_SCALE,
    roi_full_every: RoiFullEveryOpt = ROI_FULL_EVERY,
    roi_min_score: RoiMinScoreOpt = ROI_MIN_SCORE,
    roi_max_tracks: RoiMaxTracksOpt = ROI_MAX_TRACKS,
    roi_crowd_hold: RoiCrowdHoldOpt = ROI_CROWD_HOLD,
    ort_opt_level: OptLevelOpt = DEFAULT_OPT_LEVEL,
    spinning: SpinningOpt = False,
    precision: PrecisionOpt = Precision.auto,
    progress: ProgressOpt = None,
    quiet: QuietOpt = False,
    fmt: FormatOpt = None,
) -> None:
    """Poses of every face in every frame of a video, as CSV (or Parquet): one row per face
    per frame (frame, time_s, face_id, box, det_score, yaw, pitch, roll, rotation matrix,
    confidence, five landmarks, head position in metres; a frame without faces is one row
    with empty pose fields). time_s is the container's timestamp of each frame."""
    _run_stream(source, out, annotate, model, max_faces, smooth, every, det_size, threads,
                progress, quiet, flip_average, provider, focal_px, fov,
                _tuning(ort_opt_level, spinning, roi, roi_size, roi_scale, roi_full_every,
                        roi_min_score, roi_max_tracks, roi_crowd_hold, precision), fmt)


@app.command()
@handled
def webcam(
    device: Annotated[int, typer.Option("--device", "-d", help="Camera index.")] = 0,
    out: OutCsvOpt = None,
    annotate: AnnotateOpt = None,
    model: ModelOpt = None,
    max_faces: MaxFacesOpt = 0,
    smooth: SmoothOpt = True,
    every: EveryOpt = 1,
    det_size: DetSizeOpt = DET_SIZE,
    threads: ThreadsOpt = 0,
    flip_average: FlipOpt = None,
    provider: ProviderOpt = None,
    focal_px: FocalOpt = None,
    fov: FovOpt = DEFAULT_FOV_DEG,
    roi: RoiOpt = True,
    roi_size: RoiSizeOpt = ROI_SIZE,
    roi_scale: RoiScaleOpt = ROI_SCALE,
    roi_full_every: RoiFullEveryOpt = ROI_FULL_EVERY,
    roi_min_score: RoiMinScoreOpt = ROI_MIN_SCORE,
    roi_max_tracks: RoiMaxTracksOpt = ROI_MAX_TRACKS,
    roi_crowd_hold: RoiCrowdHoldOpt = ROI_CROWD_HOLD,
    ort_opt_level: OptLevelOpt = DEFAULT_OPT_LEVEL,
    spinning: SpinningOpt = False,
    precision: PrecisionOpt = Precision.auto,
    quiet: QuietOpt = False,
) -> None:
    """Live poses from a camera (stale frames are dropped); stop with Ctrl-C."""
    _run_stream(device, out, annotate, model, max_faces, smooth, every, det_size, threads,
                False, quiet, flip_average, provider, focal_px, fov,
                _tuning(ort_opt_level, spinning, roi, roi_size, roi_scale, roi_full_every,
                        roi_min_score, roi_max_tracks, roi_crowd_hold, precision))


@app.command()
@handled
def image(
    images: Annotated[list[Path], typer.Argument(readable=False, help="Image files.")],
    out: OutCsvOpt = None,
    model: ModelOpt = None,
    max_faces: MaxFacesOpt = 0,
    det_size: DetSizeOpt = DET_SIZE,
    threads: ThreadsOpt = 0,
    flip_average: FlipOpt = None,
    provider: ProviderOpt = None,
    focal_px: FocalOpt = None,
    fov: FovOpt = DEFAULT_FOV_DEG,
    ort_opt_level: OptLevelOpt = DEFAULT_OPT_LEVEL,
    spinning: SpinningOpt = False,
    precision: PrecisionOpt = Precision.auto,
) -> None:
    """Poses of the faces in still images: the video command's CSV with a leading 'image'
    column."""
    from . import runner
    from .sinks import CsvSink, StdoutSink, check_outputs
    from .sources import ImageFiles

    opts = _options(model, det_size, threads, max_faces, flip_average=flip_average,
                    provider=provider, focal_px=focal_px, fov_deg=fov,
                    **_tuning(ort_opt_level, spinning, precision=precision))
    source = ImageFiles(list(images))
    check_outputs(source.input_files, [out])
    parts = runner.build_parts(opts)
    sink = (functools.partial(CsvSink, out, prefix_column="image", partial=True)
            if out is not None else functools.partial(StdoutSink, "image"))
    stats = runner.run(opts, parts, source, [sink])
    if out is not None:
        _say(f"asgapp: {stats.frames} images, {stats.faces} faces -> {out}")


@app.command()
@handled
def batch(
    in_dir: Annotated[Path, typer.Argument(readable=False, help="Folder of videos.")],
    out_dir: Annotated[Path, typer.Option("--out-dir", readable=False,
                                          help="One table per video goes here.")],
    workers: Annotated[int, typer.Option(
        "--workers", "-j", min=1, help="Videos processed in parallel: local worker "
                                       "processes, or Ray actors with --engine ray.")] = 1,
    model: ModelOpt = None,
    max_faces: MaxFacesOpt = 0,
    smooth: SmoothOpt = False,
    every: EveryOpt = 1,
    det_size: DetSizeOpt = DET_SIZE,
    threads: Annotated[int, typer.Option(
        "--threads", min=0, help="onnxruntime threads per model per worker (0: cores / "
                                 "workers; with --engine ray: 1, and each actor reserves "
                                 "that many CPUs of its node).")] = 0,
    flip_average: FlipOpt = None,
    provider: ProviderOpt = None,
    focal_px: FocalOpt = None,
    fov: FovOpt = DEFAULT_FOV_DEG,
    roi: RoiOpt = True,
    roi_size: RoiSizeOpt = ROI_SIZE,
    roi_scale: RoiScaleOpt = ROI_SCALE,
    roi_full_every: RoiFullEveryOpt = ROI_FULL_EVERY,
    roi_min_score: RoiMinScoreOpt = ROI_MIN_SCORE,
    roi_max_tracks: RoiMaxTracksOpt = ROI_MAX_TRACKS,
    roi_crowd_hold: RoiCrowdHoldOpt = ROI_CROWD_HOLD,
    ort_opt_level: OptLevelOpt = DEFAULT_OPT_LEVEL,
    spinning: SpinningOpt = False,
    precision: PrecisionOpt = Precision.auto,
    progress: ProgressOpt = None,
    fmt: FormatOpt = None,
    engine: Annotated[Engine, typer.Option(
        "--engine", help="local: worker processes on this machine; ray: Ray actors on a "
                         "cluster (pip install 'asgpose[ray]'; input and output folders "
                         "must be paths every node sees).")] = Engine.local,
    address: Annotated[str | None, typer.Option(
        "--address", help="With --engine ray: the cluster to join (HOST:PORT, auto, "
                          "ray://HOST:PORT). Default: start a local Ray.")] = None,
    manifest: Annotated[bool, typer.Option(
        "--manifest/--no-manifest", help="Also write OUT_DIR/_manifest.csv (.parquet with "
                                         "--format parquet): one row per video with its "
                                         "path, output, status, exit code, frames, faces, "
                                         "the model's sha256 and the asgpose version.")] = False,
) -> None:
    """Every video of a folder to OUT_DIR/<stem>.csv (.parquet), in parallel; reruns skip
    finished files."""
    from . import batch as batch_mod
    from .sinks import table_format_of

    executor = None
    if engine is Engine.ray:
        from .cluster import RayExecutor, require_ray

        require_ray()
        executor = RayExecutor(address, workers)
    elif address is not None:
        raise AppError(ExitCode.USAGE, "--address is for --engine ray")
    planned = batch_mod.prepare(in_dir, out_dir, table_format_of(None, fmt), manifest)
    opts = _options(model, det_size, threads, max_faces, smooth, every, flip_average, provider,
                    focal_px, fov, **_tuning(ort_opt_level, spinning, roi, roi_size, roi_scale,
                                             roi_full_every, roi_min_score, roi_max_tracks,
                                             roi_crowd_hold, precision))

    with _progress(len(planned.todo), progress, unit="file") as bar:
        def on_file(r: batch_mod.FileResult) -> None:
            if r.code:
                _say(f"asgapp: {r.name}: {r.message}")
            bar.update(1)

        summary = batch_mod.run(planned, opts, workers, on_file, executor)
    _say(f"asgapp: batch: {summary.line()}")
    if summary.failures:
        raise typer.Exit(int(ExitCode.BATCH_FAILURES))


@app.command()
@handled
def plot(
    csv: Annotated[Path, typer.Argument(readable=False, help="Poses CSV written by asgapp.")],
    out: Annotated[Path, typer.Option("--out", "-o", readable=False,
                                      help="PNG to write.")] = Path("plot.png"),
) -> None:
    """Yaw, pitch and roll over time per face, as a PNG."""
    from .plot import plot_csv

    n = plot_csv(csv, out)
    _say(f"asgapp: plotted {n} face(s) -> {out}")


def main() -> None:  # pragma: no cover - console entry alias
    app()


if __name__ == "__main__":  # pragma: no cover
    app()
