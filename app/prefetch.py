"""Run an iterator ahead of its consumer in a thread, through a bounded queue."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def iter_ahead(items: Iterable[T], depth: int = 2, join_s: float = 2.0) -> Iterator[T]:
    """Yield ``items`` while a daemon thread produces the next ones (at most ``depth`` waiting).

    Useful where the producer releases the GIL (OpenCV decoding, onnxruntime). The bound keeps
    memory flat. An exception in the producer is re-raised here, at the position it happened.
    Closing the generator early stops the producer at its next item and closes the producer's
    iterator; ``join_s`` bounds the wait for a producer stuck inside one item (e.g. a blocking
    camera read).
    """
    q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        # Timed puts so that an abandoned producer notices ``stop`` instead of blocking forever.
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        it = iter(items)
        try:
            for item in it:
                if not put(item):
                    return
            put(end)
        except BaseException as e:  # handed to the consumer thread
            put(e)
        finally:
            # A generator source releases its capture here, in the thread that ran it,
            # rather than whenever it is garbage-collected.
            close = getattr(it, "close", None)
            if close is not None:
                close()

    t = threading.Thread(target=work, daemon=True)
    t.start()
    try:
        while True:
            item = q.get()
            if item is end:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        t.join(timeout=join_s)
