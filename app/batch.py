"""``asgapp batch``: every video of a folder to its own CSV, in parallel, resumable.

An output that exists is finished (CSVs appear only by atomic rename after the whole
file), so a second run skips it. Interrupted or failed files leave no output and are
redone next time.

Use: ``summary = run(prepare(in_dir, out_dir), opts, workers)``.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .errors import AppError, ExitCode, Interrupted
from .runner import Options, build_parts, run_video_to_csv
from .sources import VIDEO_EXTENSIONS, check_input


@dataclass
class Job:
    src: Path
    out: Path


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
    """The jobs of one folder; ``todo``: those without an output yet."""

    out_dir: Path
    jobs: list[Job]
    todo: list[Job]


def plan(in_dir: Path, out_dir: Path) -> list[Job]:
    """Video files of ``in_dir`` (sorted, not recursive) and their output CSVs.

    Output = ``out_dir/<stem>.csv``; inputs sharing a stem get ``<name>.csv`` instead.
    """
    files = sorted(p for p in in_dir.iterdir()
                   if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
    stems: dict[str, int] = {}
    for p in files:
        stems[p.stem] = stems.get(p.stem, 0) + 1
    return [Job(p, out_dir / (f"{p.stem}.csv" if stems[p.stem] == 1 else f"{p.name}.csv"))
            for p in files]


def prepare(in_dir: Path, out_dir: Path) -> Plan:
    """Check the folders (creating ``out_dir``) and plan the jobs; AppError when ``in_dir``
    is not a readable folder with videos or ``out_dir`` cannot be written."""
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
    jobs = plan(in_dir, out_dir)
    if not jobs:
        raise AppError(ExitCode.INPUT_UNREADABLE, f"no video files in folder: {in_dir}")
    return Plan(out_dir, jobs, [j for j in jobs if not j.out.exists()])


def run(planned: Plan, opts: Options, workers: int = 1,
        on_file: Callable[[FileResult], None] | None = None) -> Summary:
    """Process ``planned.todo``: in this process (``workers`` 1) or in a pool of workers.

    ``opts.threads`` 0: cores / workers. ``on_file`` sees each file's result as it ends (in
    completion order). An interruption aborts the files in progress (no partial CSV) and
    propagates.
    """
    if not opts.threads:
        opts = dataclasses.replace(opts, threads=default_threads(workers))
    # Load once here: a broken model is one error, not one per file.
    from .estimator import PoseEstimator

    PoseEstimator(opts.model, threads=1)
    summary = Summary(len(planned.jobs), planned.out_dir,
                      skipped=len(planned.jobs) - len(planned.todo))
    start = time.perf_counter()

    def tally(r: FileResult) -> None:
        if r.code:
            summary.failures.append(r)
        else:
            summary.done += 1
            summary.frames += r.frames
            summary.faces += r.faces
        if on_file is not None:
            on_file(r)

    if workers == 1 or len(planned.todo) <= 1:
        parts = build_parts(opts) if planned.todo else None
        for j in planned.todo:
            tally(_process(j, opts, parts))
    else:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(min(workers, len(planned.todo)), worker_init,
                                            (opts, os.getpid()))
        try:
            for r in pool.imap_unordered(work, planned.todo):
                tally(r)
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()
    summary.wall_s = time.perf_counter() - start
    return summary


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


def _on_sigterm(signum, _frame):
    if _busy:
        raise Interrupted(signum)
    # Idle in the pool's task queue: nothing to clean up.
    os._exit(128 + signum)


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


def worker_init(opts: Options, parent_pid: int | None = None) -> None:
    global _parts, _opts, _parent_pid
    # The parent handles Ctrl-C and terminates the pool (SIGTERM): the file in progress is
    # aborted (its temporary CSV removed) and the worker exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    _parent_pid = parent_pid
    if parent_pid is not None:
        _die_with_parent()
    _opts = opts
    _parts = build_parts(opts)


def _process(job: Job, opts: Options, parts,
             before_commit: Callable[[], None] | None = None) -> FileResult:
    """One file. Its failure is a FileResult (one bad file must not stop the batch); an
    interruption propagates (its CSV is discarded: ``keep_partial=False``)."""
    try:
        stats = run_video_to_csv(opts, parts, job.src, job.out, keep_partial=False,
                                 before_commit=before_commit)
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
        return _process(job, _opts, _parts, before_commit=_check_parent)
    except Interrupted as e:
        os._exit(128 + e.signum)
    finally:
        _busy = False


def default_threads(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))
