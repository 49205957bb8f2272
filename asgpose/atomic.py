"""Atomic file outputs: a reader sees the old file or the whole new one, never a part.

Torch-free and numpy-free: training, export and the runtime (``asgapp``) share it. The
primitive is :class:`TempSibling` (reserve a temporary file next to the target, then commit
it by rename or discard it); ``asgapp.sinks.reserve_output`` wraps it only to report failures
with the runtime's exit codes.
"""

from __future__ import annotations

import csv
import io
import os
import secrets
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import IO

#: Random names tried before giving up (each collision is a 1 in 2**32 event).
NAME_ATTEMPTS = 100

#: Temporary files of this process not yet committed or discarded (see :func:`discard_live`).
_LIVE: set[Path] = set()


def discard_live() -> list[Path]:
    """Remove every temporary file this process reserved and has neither committed nor
    discarded; returns them. For a process about to ``os._exit`` on an interruption (a batch
    worker): whatever path the interruption took, none of its temporaries outlives it."""
    gone = sorted(_LIVE)
    for tmp in gone:
        tmp.unlink(missing_ok=True)
    _LIVE.clear()
    return gone


class TempSibling:
    """A temporary file reserved next to ``path``: ``.NAME.XXXXXXXX`` + ``suffix``.

    Hidden (a dot name) and in the target's folder, so that :meth:`commit` is a rename within
    one file system. It is created with ``O_EXCL`` and mode 0666 less the umask: the output
    gets the permissions of any new file (``mkstemp``'s 0600 would make it private), and two
    writers of one target never share a temporary file.

    ``fd`` is the open descriptor until :meth:`open` takes it over or :meth:`close_fd` closes
    it (for writers that open the file by name: ``cv2.VideoWriter``, ``torch.save``).
    As a context manager: :meth:`commit` on a clean exit, :meth:`discard` on an exception.
    """

    def __init__(self, path: str | Path, suffix: str = ".tmp") -> None:
        self.path = Path(path)
        self.done = False
        for _ in range(NAME_ATTEMPTS):
            tmp = self.path.with_name(f".{self.path.name}.{secrets.token_hex(4)}{suffix}")
            try:
                self.fd: int | None = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                continue
            self.tmp = tmp
            _LIVE.add(tmp)
            return
        raise FileExistsError(f"no free temporary name next to {self.path}")

    def open(self, mode: str = "wb", **kwargs) -> IO:
        """The reserved file as a file object; it owns the descriptor from here on."""
        if self.fd is None:
            raise ValueError(f"the descriptor of {self.tmp} is closed already")
        fd, self.fd = self.fd, None
        try:
            return os.fdopen(fd, mode, **kwargs)
        except BaseException:
            os.close(fd)
            raise

    def close_fd(self) -> None:
        if self.fd is not None:
            fd, self.fd = self.fd, None
            os.close(fd)

    def commit(self) -> None:
        """Move the temporary file onto ``path``; on failure it is removed and the error
        raised. Whoever wrote it must have closed (and, if it matters, fsynced) it."""
        if self.done:
            return
        try:
            self.close_fd()
            os.replace(self.tmp, self.path)
        except BaseException:
            self.discard()
            raise
        self.done = True
        _LIVE.discard(self.tmp)

    def discard(self) -> None:
        """Remove the temporary file (idempotent; ``path`` is left as it was)."""
        self.done = True
        try:
            self.close_fd()
        finally:
            self.tmp.unlink(missing_ok=True)
            _LIVE.discard(self.tmp)

    def __enter__(self) -> TempSibling:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write by name; moved onto ``path`` when the block
    succeeds, removed when it raises. The parent folder is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with TempSibling(path) as tmp:
        tmp.close_fd()
        yield tmp.tmp


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def csv_text(rows: Iterable[dict], fields: Sequence[str]) -> str:
    """CSV with a header line, ``\\n`` line ends."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()
