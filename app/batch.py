"""``asgapp batch``: every video of a folder to its own CSV, in parallel, resumable.

An output that exists is finished (CSVs appear only by atomic rename after the whole
file), so a second run skips it. Interrupted or failed files leave no output and are
redone next time.
"""

from __future__ import annotations

import os
import signal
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


def _on_sigterm(signum, _frame):
    if _busy:
        raise Interrupted(signum)
    # Idle in the pool's task queue: nothing to clean up.
    os._exit(128 + signum)


def worker_init(opts: Options) -> None:
    global _parts, _opts, _in_pool
    # The parent handles Ctrl-C and terminates the pool (SIGTERM): the file in progress is
    # aborted (its temporary CSV removed) and the worker exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    _in_pool = True
    _opts = opts
    _parts = build_parts(opts)


def work(job: Job) -> tuple[str, int, str, int, float]:
    """-> (input name, exit code, message, frames, wall seconds)."""
    global _busy
    assert _opts is not None
    try:
        _busy = True
        stats = run_video_to_csv(_opts, _parts, job.src, job.out, keep_partial=False)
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
