"""Stop signals as exceptions, held back while an output is being created, committed or
discarded.

SIGINT and SIGTERM stop a run by raising :class:`asgapp.errors.Interrupted` in the main
thread. Raised at the wrong moment, that exception leaves a temporary file behind: a sink
that has made its file but is not yet owned by anyone, or a discard cut short before its
``unlink``. (CI saw the second: a batch worker whose parent was killed found the parent gone
before its commit, and the parent-death SIGTERM landed inside the discard that followed.)

``signal.pthread_sigmask`` does not close these windows: it masks the calling thread only,
and a process-directed signal is then taken by any other thread (the decoder's prefetch,
onnxruntime's pool), whose C handler still schedules the Python handler in the main thread.
So the hold is a flag that the Python handler reads: inside :func:`held`, a stop signal is
remembered, and raised when the outermost hold ends.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

from .errors import Interrupted

#: Signals that stop a run (Ctrl-C, kill, a batch worker's dying parent).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_depth = 0
_pending: int | None = None


def raise_interrupted(signum: int, _frame=None) -> None:
    """The stop signals' handler: :class:`Interrupted` now, or when the hold ends."""
    global _pending
    if _depth > 0:
        # The first signal decides the exit code (TERMINATED vs INTERRUPTED).
        if _pending is None:
            _pending = signum
        return
    raise Interrupted(signum)


def pending() -> int | None:
    """The stop signal that arrived during the current hold, if any."""
    return _pending


@contextmanager
def held() -> Iterator[None]:
    """Hold back stop signals for the block (the handler must be :func:`raise_interrupted`,
    or call it). Re-entrant. At the end of the outermost hold a held signal is raised as
    :class:`Interrupted`, chained to whatever exception the block raised: an interruption
    stops the run even if the block failed for another reason."""
    global _depth, _pending
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0 and _pending is not None:
            signum, _pending = _pending, None
            raise Interrupted(signum)


def install() -> dict[int, object]:
    """Install :func:`raise_interrupted` for the stop signals; returns the old handlers."""
    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        signal.signal(s, raise_interrupted)
    return old


def restore(old: dict[int, object]) -> None:
    for s, h in old.items():
        signal.signal(s, h)  # type: ignore[arg-type]
