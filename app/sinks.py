"""Result sinks. The CSV sink writes ``docs/PIPELINE.md``'s schema atomically.

Sinks are context managers (:class:`Sink`): ``with CsvSink(path) as sink: sink.write(res)``
commits on a clean exit and discards on an exception. An interruption (SIGINT/SIGTERM as
:class:`~asgapp.errors.Interrupted`, Ctrl-C, a closed stdout) commits the finished frames of
a sink opened with ``partial=True`` (what ``asgapp video`` does) and discards the others
(``asgapp batch``). The CSV is written to a hidden temporary file next to the target
(:class:`asgpose.atomic.TempSibling`), flushed after every frame, so a partial result is
always whole frames.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np

from asgpose.atomic import TempSibling

from .errors import AppError, ExitCode, Interrupted, StdoutClosed
from .results import FrameResult

#: Schema version 2 (``docs/PIPELINE.md`` §7). Version 1 was the columns up to ``confidence``;
#: version 2 appends the detector's five landmarks and the head position, so a reader of
#: version 1 that selects columns by name or position keeps working.
SCHEMA_VERSION = 2
#: The five YuNet points, named for the subject: the right eye is on the image's left.
LANDMARK_NAMES = ("reye", "leye", "nose", "rmouth", "lmouth")
COLUMNS = ("frame", "time_s", "face_id", "x", "y", "w", "h", "det_score", "yaw", "pitch",
           "roll", "r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22", "confidence",
           *(f"{n}_{a}" for n in LANDMARK_NAMES for a in "xy"), "pos_x", "pos_y", "pos_z")
HEADER = ",".join(COLUMNS)


def format_rows(res: FrameResult) -> list[str]:
    """CSV lines (no newline) of one frame; one empty-pose line when it has no face.

    Formats (printf): frame %d, time_s %.4f, face_id %d, x y w h %.2f, det_score %.4f,
    angles %.3f, r %.6f, confidence %.4f, landmarks %.2f, position %.4f (metres).
    """
    head = f"{res.index},{res.time_s:.4f}"
    if len(res) == 0:
        return [head + "," * (len(COLUMNS) - 2)]
    k_faces = len(res)
    lms = (np.full((k_faces, 5, 2), np.nan) if res.landmarks is None
           else np.asarray(res.landmarks, np.float64).reshape(k_faces, 5, 2))
    pos = (np.full((k_faces, 3), np.nan) if res.position is None
           else np.asarray(res.position, np.float64).reshape(k_faces, 3))
    lines = []
    for k in range(k_faces):
        x0, y0, x1, y1 = (float(v) for v in res.boxes[k])
        pitch, yaw, roll = (float(v) for v in res.euler_deg[k])
        r = ",".join(f"{float(v):.6f}" for v in np.asarray(res.R[k]).reshape(9))
        lines.append(f"{head},{int(res.face_ids[k])},{x0:.2f},{y0:.2f},{x1 - x0:.2f},"
                     f"{y1 - y0:.2f},{float(res.det_scores[k]):.4f},{yaw:.3f},{pitch:.3f},"
                     f"{roll:.3f},{r},{float(res.confidence[k]):.4f},"
                     + ",".join(f"{float(v):.2f}" for v in lms[k].reshape(10)) + ","
                     + ",".join(f"{float(v):.4f}" for v in pos[k]))
    return lines


def reserve_output(path: str | Path, suffix: str = ".tmp") -> TempSibling:
    """:class:`asgpose.atomic.TempSibling` of ``path``; OUTPUT_UNWRITABLE if impossible."""
    path = Path(path)
    if path.is_dir():
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output path is a directory: {path}")
    if not path.parent.is_dir():
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output folder does not exist: {path.parent}")
    try:
        tmp = TempSibling(path, suffix)
    except OSError as e:
        raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                       f"cannot write to {path.parent}: {e.strerror or e}") from e
    if path.exists() and not os.access(path, os.W_OK):
        tmp.discard()
        raise AppError(ExitCode.OUTPUT_UNWRITABLE, f"output not writable: {path}")
    return tmp


def write_error(path: str | Path, e: OSError) -> AppError:
    """The runtime's error for a failed write or commit of ``path``."""
    return AppError(ExitCode.OUTPUT_UNWRITABLE, f"cannot write {path}: {e.strerror or e}")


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


#: Endings that keep a ``partial=True`` sink's finished frames (StdoutClosed is one).
INTERRUPTIONS = (Interrupted, KeyboardInterrupt)


class Sink:
    """What a sink is to its owner: ``write(result)`` per frame, ``close()`` commits,
    ``abort()`` discards, and, as a context manager, the one policy of which of the two an
    ending gets (the module docstring). ``partial``: commit on an interruption too."""

    needs_image = False
    partial = False

    def write(self, res: FrameResult) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Sink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None or (self.partial and issubclass(exc_type, INTERRUPTIONS)):
            self.close()
        else:
            self.abort()


class CsvSink(Sink):
    """The poses CSV at ``path``, committed by rename (``close``) or discarded (``abort``).

    ``prefix_column``: an extra first column (``image`` for the image command) filled from
    ``FrameResult.origin``. ``before_commit``: called just before the rename; whatever it
    raises discards the file instead (a batch worker whose parent died commits nothing).
    """

    def __init__(self, path: str | Path, prefix_column: str | None = None,
                 before_commit: Callable[[], None] | None = None, partial: bool = False) -> None:
        self.path = Path(path)
        self.staged = reserve_output(self.path)
        self.prefix_column = prefix_column
        self.before_commit = before_commit
        self.partial = partial
        self.frames = 0
        self.rows = 0
        self.fh: IO[str] | None = None
        try:
            self.fh = self.staged.open("w", newline="\n", encoding="utf-8")
            # A full disk fails here already: nobody else holds the temporary file yet.
            self._write([_header(prefix_column)])
        except BaseException:
            self.abort()
            raise

    def _write(self, lines: list[str]) -> None:
        assert self.fh is not None
        try:
            self.fh.write("".join(line + "\n" for line in lines))
            self.fh.flush()
        except OSError as e:
            raise write_error(self.path, e) from e

    def write(self, res: FrameResult) -> None:
        lines = _lines(res, self.prefix_column)
        # One write per frame: an interruption between frames never splits one.
        self._write(lines)
        self.frames += 1
        self.rows += len(lines)

    def close(self) -> None:
        """Commit: fsync, ``before_commit``, rename. Whatever fails discards the file."""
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
            self.staged.commit()
        except OSError as e:
            self.staged.discard()
            raise write_error(self.path, e) from e
        except BaseException:
            self.staged.discard()
            raise

    def abort(self) -> None:
        if self.fh is not None:
            fh, self.fh = self.fh, None
            _close_quietly(fh)
        self.staged.discard()


class StdoutSink(Sink):
    """The same CSV streamed to stdout (``--out`` omitted), flushed per frame.

    A reader that closes the pipe (``| head``) raises :class:`StdoutClosed`; any other write
    failure (``> /dev/full``) is OUTPUT_UNWRITABLE. After either, the sink writes nothing more.
    What it wrote is out already: ``close`` and ``abort`` only flush.
    """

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

    def close(self) -> None:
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


def read_csv(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Read a poses CSV back: header and rows as dicts of strings (tests, ``plot``)."""
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows
