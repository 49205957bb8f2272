"""``asgapp batch``: every video of a folder to its own CSV, in parallel, resumable.

An output that exists is finished (CSVs appear only by atomic rename after the whole
file), so a second run skips it. Interrupted or failed files leave no output and are
redone next time.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import AppError, ExitCode, Interrupted
from .runner import Options, build_parts, run_video_to_csv
from .sources import VIDEO_EXTENSIONS


@dataclass
class Job:
    src: Path
    out: Path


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


_parts = None
_opts: Options | None = None
#: True while a pool worker processes a file (its SIGTERM then aborts the file first).
_busy = False
_in_pool = False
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
    global _parts, _opts, _in_pool, _parent_pid
    # The parent handles Ctrl-C and terminates the pool (SIGTERM): the file in progress is
    # aborted (its temporary CSV removed) and the worker exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    _in_pool = True
    _parent_pid = parent_pid
    if parent_pid is not None:
        _die_with_parent()
    _opts = opts
    _parts = build_parts(opts)


def work(job: Job) -> tuple[str, int, str, int, float]:
    """-> (input name, exit code, message, frames, wall seconds)."""
    global _busy
    assert _opts is not None
    try:
        _busy = True
        stats = run_video_to_csv(_opts, _parts, job.src, job.out, keep_partial=False,
                                 before_commit=_check_parent if _in_pool else None)
        return job.src.name, 0, "", stats.frames, stats.wall_s
    except AppError as e:
        return job.src.name, int(e.code), e.message, 0, 0.0
    except Interrupted as e:
        if _in_pool:
            os._exit(128 + e.signum)
        return job.src.name, 128 + e.signum, "interrupted", 0, 0.0
    except Exception as e:  # noqa: BLE001 - one bad file must not stop the batch
        return job.src.name, int(ExitCode.INTERNAL), f"{type(e).__name__}: {e}", 0, 0.0
    finally:
        _busy = False


def default_threads(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))
