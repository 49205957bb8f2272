"""Result sinks. The CSV sink writes ``docs/PIPELINE.md``'s schema atomically.

The CSV is written to a hidden temporary file next to the target, flushed after every
frame, and moved onto the target with ``os.replace`` on close. Interrupted runs close
with ``partial=True``: the finished frames become the output, always whole frames.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO

import numpy as np

from .errors import AppError, ExitCode, StdoutClosed
from .results import FrameResult

COLUMNS = ("frame", "time_s", "face_id", "x", "y", "w", "h", "det_score", "yaw", "pitch",
           "roll", "r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22", "confidence")
HEADER = ",".join(COLUMNS)


def format_rows(res: FrameResult) -> list[str]:
    """CSV lines (no newline) of one frame; one empty-pose line when it has no face.

    Formats (printf): frame %d, time_s %.4f, face_id %d, x y w h %.2f, det_score %.4f,
    angles %.3f, r %.6f, confidence %.4f.
    """
    head = f"{res.index},{res.time_s:.4f}"
    if len(res) == 0:
        return [head + "," * (len(COLUMNS) - 2)]
    lines = []
    for k in range(len(res)):
        x0, y0, x1, y1 = (float(v) for v in res.boxes[k])
        pitch, yaw, roll = (float(v) for v in res.euler_deg[k])
        r = ",".join(f"{float(v):.6f}" for v in np.asarray(res.R[k]).reshape(9))
        lines.append(f"{head},{int(res.face_ids[k])},{x0:.2f},{y0:.2f},{x1 - x0:.2f},"
                     f"{y1 - y0:.2f},{float(res.det_scores[k]):.4f},{yaw:.3f},{pitch:.3f},"
                     f"{roll:.3f},{r},{float(res.confidence[k]):.4f}")
    return lines


def open_atomic(path: str | Path, suffix: str = ".tmp") -> tuple[Path, Path, int]:
    """Reserve a temporary sibling of ``path``; raise OUTPUT_UNWRITABLE if impossible."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output path is a directory: {path}")
    if not parent.is_dir():
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output folder does not exist: {parent}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=parent)
    except OSError as e:
        raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                       f"cannot write to {parent}: {e.strerror or e}") from e
    if path.exists() and not os.access(path, os.W_OK):
        os.close(fd)
        os.unlink(tmp)
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output not writable: {path}")
    os.chmod(tmp, 0o666 & ~_umask())
    return path, Path(tmp), fd


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file: the same inode (hard links, symlinks, ``./x``), or,
    when one does not exist yet, the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(inputs: Iterable[str | Path], outputs: Iterable[str | Path | None]) -> None:
    """Refuse (OUTPUT_UNWRITABLE) an output that is one of the inputs or another output.

    Outputs are moved onto their path at the end: onto an input that would replace the input
    with the output, onto another output it would lose that one.
    """
    outs = [Path(o) for o in outputs if o is not None]
    ins = [Path(i) for i in inputs]
    for k, out in enumerate(outs):
        for src in ins:
            if same_file(out, src):
                raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                               f"output would overwrite the input: {out}")
        for other in outs[:k]:
            if same_file(out, other):
                raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                               f"two outputs are the same file: {other} and {out}")


class CsvSink:
    """``write(result)`` per frame; ``close(partial=False)`` commits, ``abort()`` discards.

    ``prefix_column``: an extra first column (``image`` for the image command) filled from
    ``FrameResult.origin``. ``before_commit``: called just before the rename; whatever it
    raises discards the file instead (a batch worker whose parent died commits nothing).
    """

    needs_image = False

    def __init__(self, path: str | Path, prefix_column: str | None = None,
                 before_commit: Callable[[], None] | None = None) -> None:
        self.path, self.tmp, fd = open_atomic(path)
        self.prefix_column = prefix_column
        self.before_commit = before_commit
        self.frames = 0
        self.rows = 0
        self.fh: IO[str] | None = None
        try:
            self.fh = os.fdopen(fd, "w", newline="\n", encoding="utf-8")
            # A full disk fails here already: nobody else holds the temporary file yet.
            self._write([_header(prefix_column)])
        except BaseException:
            if self.fh is None:
                os.close(fd)
            self.abort()
            raise

    def _write(self, lines: list[str]) -> None:
        assert self.fh is not None
        try:
            self.fh.write("".join(line + "\n" for line in lines))
            self.fh.flush()
        except OSError as e:
            raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                           f"cannot write {self.path}: {e.strerror or e}") from e

    def write(self, res: FrameResult) -> None:
        lines = _lines(res, self.prefix_column)
        # One write per frame: an interruption between frames never splits one.
        self._write(lines)
        self.frames += 1
        self.rows += len(lines)

    def close(self, partial: bool = False) -> None:
        """Commit. ``partial`` only documents intent: the file holds whole frames either way."""
        if self.fh is None:
            return
        fh, self.fh = self.fh, None
        try:
            try:
                fh.flush()
                os.fsync(fh.fileno())
            finally:
                _close_quietly(fh)
            if self.before_commit is not None:
                self.before_commit()
            os.replace(self.tmp, self.path)
        except OSError as e:
            self._unlink()
            raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                           f"cannot write {self.path}: {e.strerror or e}") from e
        except BaseException:
            self._unlink()
            raise

    def abort(self) -> None:
        if self.fh is not None:
            fh, self.fh = self.fh, None
            _close_quietly(fh)
        self._unlink()

    def _unlink(self) -> None:
        try:
            os.unlink(self.tmp)
        except FileNotFoundError:
            pass


class StdoutSink:
    """The same CSV streamed to stdout (``--out`` omitted), flushed per frame.

    A reader that closes the pipe (``| head``) raises :class:`StdoutClosed`; any other write
    failure (``> /dev/full``) is OUTPUT_UNWRITABLE. After either, the sink writes nothing more.
    """

    needs_image = False

    def __init__(self, prefix_column: str | None = None, stream: IO[str] | None = None) -> None:
        import sys

        self.stream = stream or sys.stdout
        self.prefix_column = prefix_column
        self.frames = 0
        self.failed = False
        self._emit(_header(prefix_column) + "\n")

    def _emit(self, text: str) -> None:
        if self.failed:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except OSError as e:
            self.failed = True
            discard_stream(self.stream)
            if isinstance(e, BrokenPipeError):
                raise StdoutClosed() from e
            raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                           f"cannot write to stdout: {e.strerror or e}") from e

    def write(self, res: FrameResult) -> None:
        lines = _lines(res, self.prefix_column)
        self._emit("".join(line + "\n" for line in lines))
        self.frames += 1

    def close(self, partial: bool = False) -> None:
        self._emit("")

    def abort(self) -> None:
        try:
            self._emit("")
        except (AppError, StdoutClosed):
            pass  # cleanup: the failure that led here is the one to report


def discard_stream(stream: IO[str]) -> None:
    """Point a failed stream's descriptor at /dev/null.

    What is still buffered would fail again when the interpreter flushes it at exit, with a
    traceback-like "Exception ignored" on stderr and exit status 120.
    """
    try:
        fd = stream.fileno()
    except (OSError, ValueError, AttributeError):
        return  # not a file (io.StringIO): nothing is flushed at exit
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def _close_quietly(fh: IO) -> None:
    try:
        fh.close()
    except OSError:
        pass


def _header(prefix_column: str | None) -> str:
    return HEADER if prefix_column is None else f"{prefix_column},{HEADER}"


def _lines(res: FrameResult, prefix_column: str | None) -> list[str]:
    """The CSV rows of one frame, with ``res.origin`` first when there is a prefix column."""
    lines = format_rows(res)
    if prefix_column is None:
        return lines
    return [f"{_csv_field(res.origin)},{line}" for line in lines]


def _csv_field(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Read a poses CSV back: header and rows as dicts of strings (tests, ``plot``)."""
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows
