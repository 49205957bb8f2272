"""iter_ahead: order, producer errors, early close (shared by decode prefetch and detect-ahead)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from asgapp.prefetch import iter_ahead
from asgapp.sources import Frame, Prefetch


def test_yields_all_items_in_order():
    assert list(iter_ahead(iter(range(50)), depth=3)) == list(range(50))


def test_producer_error_is_raised_after_the_items_before_it():
    def items():
        yield 1
        yield 2
        raise ValueError("bad frame")

    got = []
    with pytest.raises(ValueError, match="bad frame"):
        for x in iter_ahead(items(), depth=4):
            got.append(x)
    assert got == [1, 2]


def test_early_close_stops_the_producer():
    produced = []
    done = threading.Event()

    def items():
        try:
            for k in range(1000):
                produced.append(k)
                yield k
        finally:
            done.set()

    it = iter_ahead(items(), depth=2)
    assert next(it) == 0
    it.close()  # joins the producer: it must notice the stop and leave its loop
    assert done.wait(5.0)
    assert len(produced) < 10  # bounded queue: it never ran far ahead


def test_prefetch_source_keeps_frames_and_attributes():
    class Src:
        fps = 25.0
        live = False

        def __len__(self):
            return 3

        def __iter__(self):
            for k in range(3):
                yield Frame(k, k / 25.0, np.full((2, 2, 3), k, np.uint8))

    p = Prefetch(Src(), depth=2)
    assert (len(p), p.fps, p.live) == (3, 25.0, False)
    assert [int(f.image[0, 0, 0]) for f in p] == [0, 1, 2]
