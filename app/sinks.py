"""Result sinks. The CSV sink writes ``docs/PIPELINE.md``'s schema atomically.

Sinks are context managers (:class:`Sink`): ``with CsvSink(path) as sink: sink.write(res)``
commits on a clean exit and discards on an exception. An interruption (SIGINT/SIGTERM as
:class:`~asgapp.errors.Interrupted`, Ctrl-C, a closed stdout) commits the finished frames of
a sink opened with ``partial=True`` (what ``asgapp video`` does) and discards the others
(``asgapp batch``). The CSV is written to a hidden temporary file next to the target
(:class:`asgpose.atomic.TempSibling`), flushed after every frame, so a partial result is
always whole frames.

The same table can be written as Parquet (:class:`ParquetSink`, ``--format parquet``; pyarrow,
the ``parquet`` extra, imported only then): the CSV's columns in its order, ``frame`` and
``face_id`` int64, every other column float64, empty CSV fields as nulls, and the values the
CSV holds (each row is formatted as the CSV line, then parsed back), so the two formats of a
run read back the same numbers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from asgpose.atomic import TempSibling

from . import extras, interrupts
from .errors import AppError, ExitCode, Interrupted, StdoutClosed
from .results import FrameResult

if TYPE_CHECKING:
    import pyarrow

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
#: The columns of integers; every other column is a float (``parquet_schema``).
INT_COLUMNS = frozenset({"frame", "face_id"})
#: Columns that every row fills, a frame without faces too.
REQUIRED_COLUMNS = frozenset({"frame", "time_s"})
#: Rows buffered before a Parquet row group is written (memory per sink: a few MB).
ROW_GROUP_ROWS = 16384


class TableFormat(StrEnum):
    """The file format of a poses table (``--format``)."""

    csv = "csv"
    parquet = "parquet"

    @property
    def suffix(self) -> str:
        return f".{self.value}"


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
        # A stop signal must not cut a commit or a discard short (the temporary file would
        # stay behind): it is held, and raised once the sink is committed or gone.
        with interrupts.held():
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
            _commit_staged(fh, self.staged, self.before_commit)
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


def _commit_staged(fh: IO[Any], staged: TempSibling,
                   before_commit: Callable[[], None] | None) -> None:
    """Flush and fsync ``fh``, close it, run ``before_commit``, then rename ``staged`` into
    place: the file appears complete or not at all. The caller discards on failure."""
    try:
        fh.flush()
        os.fsync(fh.fileno())
    finally:
        _close_quietly(fh)
    if before_commit is not None:
        before_commit()
    staged.commit()


def require_pyarrow() -> Any:
    """The ``pyarrow`` module (its ``parquet`` writer loaded); USAGE (one line) when the
    ``parquet`` extra is not installed."""
    return extras.require(("pyarrow", "pyarrow.parquet"), "parquet",
                          "--format parquet needs pyarrow")


def parquet_schema() -> pyarrow.Schema:
    """The Parquet schema of the poses table: ``COLUMNS`` in order, int64 for
    ``INT_COLUMNS``, float64 otherwise; only ``REQUIRED_COLUMNS`` are non-nullable. The
    metadata carries ``asgapp.schema_version`` (``SCHEMA_VERSION``)."""
    pa = require_pyarrow()
    return pa.schema([pa.field(c, pa.int64() if c in INT_COLUMNS else pa.float64(),
                               nullable=c not in REQUIRED_COLUMNS) for c in COLUMNS],
                     metadata={"asgapp.schema_version": str(SCHEMA_VERSION)})


def row_values(line: str) -> list[int | float | None]:
    """One CSV line of :func:`format_rows` -> its typed values (None for an empty field;
    ``nan`` stays NaN), the way any CSV reader given ``parquet_schema``'s types reads it."""
    return [None if f == "" else int(f) if c in INT_COLUMNS else float(f)
            for c, f in zip(COLUMNS, line.split(","), strict=True)]


class ParquetSink(Sink):
    """The poses table as Parquet at ``path``: the same rows and values as :class:`CsvSink`,
    in row groups of ``row_group_rows`` rows, committed (footer written, fsync, rename) or
    discarded like the CSV. A partial result (``partial=True`` and an interruption) is the
    finished frames, as for the CSV: rows are buffered per whole frame.

    AppError USAGE when pyarrow is not installed; OUTPUT_UNWRITABLE for a failed write.
    """

    def __init__(self, path: str | Path, before_commit: Callable[[], None] | None = None,
                 partial: bool = False, row_group_rows: int = ROW_GROUP_ROWS) -> None:
        pa = require_pyarrow()
        self.path = Path(path)
        self.schema = parquet_schema()
        self.before_commit = before_commit
        self.partial = partial
        self.row_group_rows = row_group_rows
        self.frames = 0
        self.rows = 0
        self._pa = pa
        self._columns: list[list[int | float | None]] = [[] for _ in COLUMNS]
        self.staged = reserve_output(self.path)
        self.fh: IO[bytes] | None = None
        self.writer: Any = None  # a pyarrow.parquet.ParquetWriter while open
        with self._aborting():
            self.fh = self.staged.open("wb")
            # Snappy, pyarrow's default, named so that every node writes the same bytes.
            self.writer = pa.parquet.ParquetWriter(self.fh, self.schema, compression="snappy")

    def write(self, res: FrameResult) -> None:
        for line in format_rows(res):
            for column, value in zip(self._columns, row_values(line), strict=True):
                column.append(value)
            self.rows += 1
        self.frames += 1
        if len(self._columns[0]) >= self.row_group_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._columns[0]:
            return
        assert self.writer is not None
        table = self._pa.Table.from_arrays(
            [self._pa.array(col, type=field.type)
             for col, field in zip(self._columns, self.schema, strict=True)],
            schema=self.schema)
        self._columns = [[] for _ in COLUMNS]
        try:
            # One row group per flush: whole frames, never split.
            self.writer.write_table(table, row_group_size=len(table))
        except OSError as e:
            raise write_error(self.path, e) from e

    def close(self) -> None:
        """Commit: the buffered rows, the footer, fsync, ``before_commit``, rename. Whatever
        fails discards the file."""
        if self.fh is None:
            return
        with self._aborting():
            self._flush()
            writer, self.writer = self.writer, None
            assert writer is not None
            writer.close()
            fh, self.fh = self.fh, None
            _commit_staged(fh, self.staged, self.before_commit)

    @contextmanager
    def _aborting(self) -> Iterator[None]:
        """Whatever fails inside discards the staged file; an OSError becomes the one-line
        OUTPUT_UNWRITABLE error."""
        try:
            yield
        except OSError as e:
            self.abort()
            raise write_error(self.path, e) from e
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        writer, self.writer = self.writer, None
        if writer is not None:
            try:
                writer.close()
            except Exception:  # noqa: BLE001 - cleanup: the failure that led here is reported
                pass
        if self.fh is not None:
            fh, self.fh = self.fh, None
            _close_quietly(fh)
        self.staged.discard()


def table_sink(fmt: TableFormat | str) -> type[CsvSink] | type[ParquetSink]:
    """The sink class that writes a poses table in ``fmt``; both take ``(path,
    before_commit=, partial=)``."""
    return ParquetSink if TableFormat(fmt) is TableFormat.parquet else CsvSink


def table_format_of(path: str | Path | None, fmt: TableFormat | str | None) -> TableFormat:
    """``fmt`` when given, else Parquet for a ``.parquet`` path and CSV for anything else."""
    if fmt is not None:
        return TableFormat(fmt)
    if path is not None and Path(path).suffix.lower() == TableFormat.parquet.suffix:
        return TableFormat.parquet
    return TableFormat.csv


def count_frames_faces(path: str | Path) -> tuple[int, int]:
    """(frames, faces) of a finished poses table (CSV, or Parquet by its ``.parquet``
    suffix): distinct ``frame`` values and rows with a ``face_id``, what the pipeline's
    Stats counted when it wrote the file."""
    if table_format_of(path, None) is TableFormat.parquet:
        pa = require_pyarrow()
        table = pa.parquet.read_table(path, columns=["frame", "face_id"])
        frames = len(set(table.column("frame").to_pylist()))
        return frames, len(table) - table.column("face_id").null_count
    _, rows = read_csv(path)
    return len({r["frame"] for r in rows}), sum(1 for r in rows if r["face_id"] != "")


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
