"""``asgapp batch``: every video of a folder to its own poses table, in parallel, resumable.

An output that exists is finished (tables appear only by atomic rename after the whole
file), so a second run skips it. Interrupted or failed files leave no output and are
redone next time.

Use: ``summary = run(prepare(in_dir, out_dir), opts, workers)``. The files run in this
process or a local pool of workers; an :class:`Executor` (``asgapp.cluster.RayExecutor``:
``--engine ray``) runs them elsewhere, with the same plan, summary and manifest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from asgpose.atomic import TempSibling, csv_text

from . import interrupts
from .errors import AppError, ExitCode, Interrupted
from .runner import Options, build_parts
from .sinks import (
    TableFormat,
    check_outputs,
    count_frames_faces,
    require_pyarrow,
    table_sink,
    write_error,
)
from .sources import VIDEO_EXTENSIONS, check_input

if TYPE_CHECKING:
    from .pipeline import Stats

#: The manifest's name in the output folder, before its format's suffix. The leading
#: underscore keeps it out of a folder read as one dataset (pyarrow, Spark and Hive skip
#: ``_`` and ``.`` names).
MANIFEST_STEM = "_manifest"
#: One row per recording of the folder, in name order (``write_manifest``).
MANIFEST_COLUMNS = ("path", "output", "status", "code", "message", "frames", "faces",
                    "model_sha256", "asgpose_version")
MANIFEST_INT_COLUMNS = frozenset({"code", "frames", "faces"})


@dataclass
class Job:
    """One recording ``src`` and the table ``out`` it becomes, in ``fmt``."""

    src: Path
    out: Path
    fmt: TableFormat = TableFormat.csv


@dataclass
class FileResult:
    """One input's outcome: ``code`` 0 (its CSV committed) or the exit code of its failure."""

    name: str
    code: int = 0
    message: str = ""
    frames: int = 0
    faces: int = 0
    wall_s: float = 0.0


@dataclass
class Summary:
    """What a batch did: ``files`` video files in the folder, of which ``done`` were processed
    now, ``skipped`` finished before, and ``failures``; frames and faces of the files done."""

    files: int
    out_dir: Path
    done: int = 0
    skipped: int = 0
    frames: int = 0
    faces: int = 0
    wall_s: float = 0.0
    failures: list[FileResult] = field(default_factory=list)

    @property
    def fps(self) -> float:
        """Frames per second of the whole batch (all workers together)."""
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def line(self) -> str:
        return (f"{self.files} files: {self.done} done, {self.skipped} skipped (finished "
                f"before), {len(self.failures)} failed; {self.frames} frames, {self.faces} "
                f"faces, {self.fps:.1f} FPS -> {self.out_dir}")


@dataclass
class Plan:
    """The jobs of one folder; ``todo``: those without an output yet; ``manifest``: where
    :func:`run` writes the manifest (None: no manifest)."""

    out_dir: Path
    jobs: list[Job]
    todo: list[Job]
    manifest: Path | None = None


class Executor(Protocol):
    """Runs a batch's files somewhere other than this machine's pool (``--engine``).

    Called once with the files to do and the options (``threads`` resolved); it reports
    every file's :class:`FileResult` through ``tally`` as it ends, and returns when all have
    been reported. An interruption (``Interrupted``, ``KeyboardInterrupt``) aborts the files
    in progress and propagates; a file's failure is its FileResult, never an exception.
    """

    #: onnxruntime threads per model per worker when ``--threads`` is 0.
    default_threads: int

    def __call__(self, todo: list[Job], opts: Options,
                 tally: Callable[[FileResult], None]) -> None: ...


def plan(in_dir: Path, out_dir: Path, fmt: TableFormat = TableFormat.csv) -> list[Job]:
    """Video files of ``in_dir`` (sorted, not recursive) and their output tables.

    Output = ``out_dir/<stem>.csv`` (``.parquet``); inputs sharing a stem get
    ``<name>.csv`` instead.
    """
    fmt = TableFormat(fmt)
    files = sorted(p for p in in_dir.iterdir()
                   if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
    stems: dict[str, int] = {}
    for p in files:
        stems[p.stem] = stems.get(p.stem, 0) + 1
    return [Job(p, out_dir / f"{p.stem if stems[p.stem] == 1 else p.name}{fmt.suffix}", fmt)
            for p in files]


def prepare(in_dir: Path, out_dir: Path, fmt: TableFormat = TableFormat.csv,
            manifest: bool = False) -> Plan:
    """Check the folders (creating ``out_dir``) and plan the jobs; AppError when ``in_dir``
    is not a readable folder with videos or ``out_dir`` cannot be written, USAGE when
    ``fmt`` is Parquet without pyarrow. ``manifest``: also plan
    ``out_dir/_manifest.<fmt>`` (OUTPUT_UNWRITABLE if a recording's table would be it)."""
    fmt = TableFormat(fmt)
    if fmt is TableFormat.parquet:
        require_pyarrow()
    check_input(in_dir)
    if not in_dir.is_dir():
        raise AppError(ExitCode.INPUT_UNREADABLE, f"not a folder: {in_dir}")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                       f"cannot create {out_dir}: {e.strerror or e}") from e
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output folder not writable: {out_dir}")
    jobs = plan(in_dir, out_dir, fmt)
    if not jobs:
        raise AppError(ExitCode.INPUT_UNREADABLE, f"no video files in folder: {in_dir}")
    manifest_path = out_dir / f"{MANIFEST_STEM}{fmt.suffix}" if manifest else None
    if manifest_path is not None:
        check_outputs([], [manifest_path, *(j.out for j in jobs)])
    return Plan(out_dir, jobs, [j for j in jobs if not j.out.exists()], manifest_path)


def run(planned: Plan, opts: Options, workers: int = 1,
        on_file: Callable[[FileResult], None] | None = None,
        executor: Executor | None = None) -> Summary:
    """Process ``planned.todo``: in this process (``workers`` 1), in a pool of workers, or
    through ``executor``; then write ``planned.manifest`` when there is one.

    ``opts.threads`` 0: cores / workers (``executor.default_threads`` with an executor).
    ``on_file`` sees each file's result as it ends (in completion order). An interruption
    aborts the files in progress (no partial table) and propagates, and no manifest is
    written.
    """
    if not opts.threads:
        opts = dataclasses.replace(opts, threads=default_threads(workers) if executor is None
                                   else executor.default_threads)
    # Load once here: a broken model is one error, not one per file.
    from .estimator import PoseEstimator

    PoseEstimator(opts.model, threads=1)
    summary = Summary(len(planned.jobs), planned.out_dir,
                      skipped=len(planned.jobs) - len(planned.todo))
    start = time.perf_counter()
    results: dict[str, FileResult] = {}

    def tally(r: FileResult) -> None:
        results[r.name] = r
        if r.code:
            summary.failures.append(r)
        else:
            summary.done += 1
            summary.frames += r.frames
            summary.faces += r.faces
        if on_file is not None:
            on_file(r)

    if executor is not None:
        if planned.todo:
            executor(planned.todo, opts, tally)
    elif workers == 1 or len(planned.todo) <= 1:
        parts = build_parts(opts) if planned.todo else None
        for j in planned.todo:
            tally(process_file(j, opts, parts))
    else:
        import multiprocessing as mp

        dump_stacks_on_sigusr1()
        pool = mp.get_context("spawn").Pool(min(workers, len(planned.todo)), worker_init,
                                            (opts, os.getpid()))
        try:
            for r in pool.imap_unordered(work, planned.todo):
                tally(r)
            pool.close()
            pool.join()
        except BaseException:
            stop_pool(pool, planned.todo)
            raise
    summary.wall_s = time.perf_counter() - start
    if planned.manifest is not None:
        write_manifest(planned, results, opts.model)
    return summary


def manifest_rows(planned: Plan, results: dict[str, FileResult],
                  model: Path) -> list[dict[str, str | int]]:
    """One row per recording of ``planned.jobs`` (MANIFEST_COLUMNS), in the plan's order.

    A file done now gives its own counts; one finished before gives its table's
    (:func:`asgapp.sinks.count_frames_faces`), so a rerun after an interruption writes the
    manifest of a clean run. ``path``: the recording's absolute path; ``output``: the
    table's name in the manifest's folder.
    """
    import asgapp

    sha256 = file_sha256(model)
    version = asgapp.__version__
    rows: list[dict[str, str | int]] = []
    for job in planned.jobs:
        r = results.get(job.src.name)
        if r is None:
            try:
                frames, faces = count_frames_faces(job.out)
            except (OSError, ValueError, KeyError) as e:  # pyarrow's errors are ValueErrors
                raise AppError(ExitCode.INPUT_CORRUPT, f"cannot read the finished table "
                                                       f"{job.out} for the manifest ({e}); "
                                                       f"delete it to redo it") from e
            r = FileResult(job.src.name, 0, "", frames, faces)
        rows.append({"path": str(job.src.absolute()), "output": job.out.name,
                     "status": "failed" if r.code else "ok", "code": r.code,
                     "message": r.message, "frames": r.frames, "faces": r.faces,
                     "model_sha256": sha256, "asgpose_version": version})
    return rows


def write_manifest(planned: Plan, results: dict[str, FileResult], model: Path) -> Path:
    """Write ``planned.manifest`` atomically (CSV, or Parquet when the plan's tables are
    Parquet, with int64 ``code``, ``frames``, ``faces`` and strings elsewhere);
    OUTPUT_UNWRITABLE if that fails."""
    path = planned.manifest
    assert path is not None
    rows = manifest_rows(planned, results, model)
    try:
        with TempSibling(path) as staged:
            if path.suffix == TableFormat.parquet.suffix:
                pa = require_pyarrow()
                schema = pa.schema([(c, pa.int64() if c in MANIFEST_INT_COLUMNS else
                                     pa.string()) for c in MANIFEST_COLUMNS])
                table = pa.Table.from_pylist(rows, schema=schema)
                with staged.open("wb") as fh:
                    pa.parquet.write_table(table, fh, compression="snappy")
                    fh.flush()
                    os.fsync(fh.fileno())
            else:
                with staged.open("w", newline="\n", encoding="utf-8") as fh:
                    fh.write(csv_text(rows, MANIFEST_COLUMNS))
                    fh.flush()
                    os.fsync(fh.fileno())
    except OSError as e:
        raise write_error(path, e) from e
    return path


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(partial(fh.read, 1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: Seconds ``Pool.terminate`` gets before the workers are killed (see :func:`stop_pool`).
TERMINATE_S = 10.0


def stop_pool(pool, jobs: list[Job], timeout: float = TERMINATE_S) -> bool:
    """Terminate ``pool`` (its workers discard the files in progress on SIGTERM), within
    ``timeout`` seconds. Returns whether it ended cleanly.

    ``Pool.terminate`` can wedge for good on a race among its handler threads and dying
    workers (CPython gh-78178 and gh-96995, open; CI saw a Ctrl-C'd batch hang once in many
    runs). It runs in a thread here: past the timeout the workers are killed (SIGKILL), their
    temporaries removed (:func:`remove_temporaries`), and the wedged handler threads, daemons,
    are left to the process exit.
    """
    import threading

    t = threading.Thread(target=lambda: (pool.terminate(), pool.join()), daemon=True,
                         name="asgapp-pool-stop")
    t.start()
    t.join(timeout)
    if not t.is_alive():
        return True
    for proc in list(getattr(pool, "_pool", [])):
        if proc.exitcode is None:
            proc.kill()
    for proc in list(getattr(pool, "_pool", [])):
        proc.join(timeout)
    remove_temporaries(jobs)
    return False


def remove_temporaries(jobs: list[Job]) -> list[Path]:
    """Delete the temporary siblings of ``jobs``' outputs (``.NAME.XXXXXXXX.tmp``, the names
    :class:`asgpose.atomic.TempSibling` gives) and return them: what a worker killed by
    SIGKILL, or lost with its node, could not discard itself. Only for when no worker of
    this batch is writing any more (one batch per output folder at a time)."""
    removed = []
    for folder in {j.out.parent for j in jobs}:
        names = {j.out.name for j in jobs if j.out.parent == folder}
        try:
            entries = list(folder.iterdir())
        except OSError:
            continue
        for p in entries:
            m = _TEMPORARY.match(p.name)
            if m is not None and m.group(1) in names:
                p.unlink(missing_ok=True)
                removed.append(p)
    return sorted(removed)


#: ``TempSibling``'s name for a temporary file of NAME: ``.NAME.`` + 8 hex digits + ``.tmp``.
_TEMPORARY = re.compile(r"^\.(.+)\.[0-9a-f]{8}\.tmp$")


_parts = None
_opts: Options | None = None
#: True while a pool worker processes a file (its SIGTERM then aborts the file first).
_busy = False
#: The pid of the ``asgapp batch`` that started this pool worker.
_parent_pid: int | None = None
#: prctl(2) option: a signal for this process when the thread that forked it dies.
PR_SET_PDEATHSIG = 1
#: Seconds between checks of the parent where prctl is unavailable (not Linux).
PARENT_POLL_S = 0.5


def _on_sigterm(signum, frame):
    if _busy:
        interrupts.raise_interrupted(signum, frame)
        return
    # Idle in the pool's task queue: nothing should be staged, and nothing may stay behind.
    _exit(128 + signum)


def _exit(code: int) -> None:
    """Leave the pool worker now. The file in progress was discarded on the way here; should
    an interruption have taken another path (one landing before a discard could start), its
    temporaries go too: a killed batch must leave nothing a rerun would have to clean."""
    from asgpose.atomic import discard_live

    discard_live()
    os._exit(code)


def _parent_alive() -> bool:
    # An orphan is re-parented (to PID 1 or a subreaper): its parent pid changes.
    return _parent_pid is None or os.getppid() == _parent_pid


def _check_parent() -> None:
    """Before a commit: a worker whose parent is gone must not publish a file (a killed batch
    has reported nothing about it, and a rerun would skip it)."""
    if not _parent_alive():
        raise Interrupted(signal.SIGTERM)


def _die_with_parent() -> None:
    """SIGTERM to this worker when its parent dies, even by SIGKILL (which gives the parent
    no chance to terminate the pool): the file in progress is aborted, as on a Ctrl-C."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no prctl: not Linux
        armed = False
    if not armed:
        import threading

        def watch() -> None:
            while _parent_alive():
                time.sleep(PARENT_POLL_S)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, daemon=True, name="asgapp-parent-watch").start()
    # The parent may have died before the signal was armed.
    if not _parent_alive():
        os._exit(128 + signal.SIGTERM)


def dump_stacks_on_sigusr1() -> None:
    """``kill -USR1 PID`` prints every thread's stack to stderr, for the batch's parent and
    its pool workers: how to see where a batch that does not stop is waiting (CI saw one
    Ctrl-C'd batch on Python 3.12 not end in 30 s, once in many runs). Not on Windows."""
    import faulthandler

    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True, chain=False)


def worker_init(opts: Options, parent_pid: int | None = None) -> None:
    global _parts, _opts, _parent_pid
    # The parent handles Ctrl-C and terminates the pool (SIGTERM): the file in progress is
    # aborted (its temporary CSV removed) and the worker exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    # A worker that dies of a fault (a decoder's segfault) says where, on the batch's stderr.
    import faulthandler

    faulthandler.enable()
    dump_stacks_on_sigusr1()
    _parent_pid = parent_pid
    if parent_pid is not None:
        _die_with_parent()
    _opts = opts
    _parts = build_parts(opts)


def run_video_to_table(opts: Options, parts, job: Job,
                       before_commit: Callable[[], None] | None = None) -> Stats:
    """One recording -> its table in ``job.fmt``, discarded on an interruption (a batch
    redoes the file); ``before_commit``: the sink's last check before the rename."""
    from . import runner
    from .sources import open_source

    source = open_source(str(job.src))
    check_outputs(source.input_files, [job.out])
    return runner.run(opts, parts, source, [partial(table_sink(job.fmt), job.out,
                                                    before_commit=before_commit,
                                                    partial=False)])


def process_file(job: Job, opts: Options, parts,
                 before_commit: Callable[[], None] | None = None) -> FileResult:
    """One file, by any engine's worker. Its failure is a FileResult (one bad file must not
    stop the batch); an interruption propagates (its table is discarded)."""
    try:
        stats = run_video_to_table(opts, parts, job, before_commit)
        return FileResult(job.src.name, 0, "", stats.frames, stats.faces, stats.wall_s)
    except AppError as e:
        return FileResult(job.src.name, int(e.code), e.message)
    except Interrupted:
        raise
    except Exception as e:  # noqa: BLE001 - a bug in one file is that file's failure
        return FileResult(job.src.name, int(ExitCode.INTERNAL), f"{type(e).__name__}: {e}")


def work(job: Job) -> FileResult:
    """A pool worker's task (after :func:`worker_init`)."""
    global _busy
    assert _opts is not None
    try:
        _busy = True
        return process_file(job, _opts, _parts, before_commit=_check_parent)
    except Interrupted as e:
        _exit(128 + e.signum)
    finally:
        _busy = False


def default_threads(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))
