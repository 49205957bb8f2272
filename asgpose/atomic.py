"""Atomic file outputs: a reader sees the old file or the whole new one, never a part.

Torch-free (numpy-free too); the runtime ``asgapp`` has its own streaming variant
(``asgapp.sinks.open_atomic``) that reports errors with its exit codes.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write; moved onto ``path`` when the block succeeds,
    removed when it raises.

    The name is fixed per process (``.NAME.tmpPID``) rather than from ``mkstemp``, so that the
    file gets the umask's permissions, not 0600. The parent folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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
