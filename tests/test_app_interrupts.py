"""Stop signals held back while an output is created, committed or discarded
(asgapp.interrupts): a signal at any of those moments still stops the run, and no temporary
file stays behind."""

from __future__ import annotations

import os
import signal
import threading
from contextlib import ExitStack
from pathlib import Path

import pytest
from asgapp import interrupts
from asgapp.errors import AppError, Interrupted
from asgapp.sinks import CsvSink, ParquetSink


@pytest.fixture
def handlers():
    old = interrupts.install()
    try:
        yield
    finally:
        interrupts.restore(old)


def _kill_self(signum: int = signal.SIGTERM) -> None:
    # The Python handler runs at the next bytecode boundary after the kill returns.
    os.kill(os.getpid(), signum)


def test_a_signal_outside_a_hold_raises_at_once(handlers):
    with pytest.raises(Interrupted) as e:
        _kill_self(signal.SIGINT)
        pytest.fail("the handler did not raise")  # pragma: no cover
    assert e.value.signum == signal.SIGINT


def test_a_held_signal_is_raised_when_the_hold_ends(handlers):
    reached = []
    with pytest.raises(Interrupted) as e:
        with interrupts.held():
            _kill_self()
            assert interrupts.pending() == signal.SIGTERM
            reached.append("after the signal")
    assert reached == ["after the signal"]
    assert e.value.signum == signal.SIGTERM
    assert interrupts.pending() is None


def test_holds_nest_and_the_first_signal_decides(handlers):
    order = []
    with pytest.raises(Interrupted) as e:
        with interrupts.held():
            with interrupts.held():
                _kill_self(signal.SIGTERM)
                _kill_self(signal.SIGINT)
            order.append("inner hold ended without raising")
    assert order == ["inner hold ended without raising"]
    assert e.value.signum == signal.SIGTERM


def test_a_held_signal_wins_over_the_blocks_own_error(handlers):
    with pytest.raises(Interrupted) as e:
        with interrupts.held():
            _kill_self()
            raise ValueError("the block's own failure")
    assert isinstance(e.value.__context__, ValueError)


def test_a_hold_without_a_signal_changes_nothing(handlers):
    with interrupts.held():
        pass
    with pytest.raises(KeyError), interrupts.held():
        raise KeyError("x")
    assert interrupts.pending() is None


class _SignalDuringAbort(CsvSink):
    """A discard that a stop signal lands in, before its file is removed."""

    def abort(self) -> None:
        _kill_self()
        super().abort()


class _SignalDuringCommit(CsvSink):
    def close(self) -> None:
        _kill_self()
        super().close()


def test_a_signal_inside_a_discard_leaves_no_temporary_file(handlers, tmp_path):
    with pytest.raises(Interrupted):
        with _SignalDuringAbort(tmp_path / "p.csv"):
            raise AppError(1, "the run failed")
    assert list(tmp_path.iterdir()) == []


def test_a_signal_inside_a_commit_lets_the_commit_finish(handlers, tmp_path):
    # The file was complete: it is published, and the run then stops.
    with pytest.raises(Interrupted):
        with _SignalDuringCommit(tmp_path / "p.csv"):
            pass
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"]


def test_the_dead_parent_race_of_a_batch_worker(handlers, monkeypatch, tmp_path):
    """What CI saw: the worker finds its parent gone before the commit (Interrupted), and the
    parent-death SIGTERM lands in the discard that follows."""
    from asgapp import batch

    monkeypatch.setattr(batch, "_parent_pid", os.getppid() + 1)  # "re-parented"
    monkeypatch.setattr(batch, "_busy", True)
    signal.signal(signal.SIGTERM, batch._on_sigterm)
    sink = CsvSink(tmp_path / "p.csv", before_commit=batch._check_parent)
    discard = sink.staged.discard

    def signalled_discard() -> None:
        _kill_self()
        discard()

    sink.staged.discard = signalled_discard  # type: ignore[method-assign]
    with pytest.raises(Interrupted):
        with sink:
            pass
    assert list(tmp_path.iterdir()) == []


def test_a_signal_while_a_sink_opens_leaves_no_temporary_file(handlers, tmp_path):
    from asgapp.runner import _enter_uninterrupted

    def open_then_signal() -> CsvSink:
        sink = CsvSink(tmp_path / "p.csv")
        _kill_self()  # the file exists, the stack does not own it yet
        return sink

    with pytest.raises(Interrupted):
        with ExitStack() as stack:
            _enter_uninterrupted(stack, open_then_signal)
            pytest.fail("the held signal was not raised")  # pragma: no cover
    assert list(tmp_path.iterdir()) == []


def test_a_parquet_discard_is_held_too(handlers, tmp_path):
    pytest.importorskip("pyarrow", reason="the parquet extra is not installed")

    class Sink(ParquetSink):
        def abort(self) -> None:
            _kill_self()
            super().abort()

    with pytest.raises(Interrupted):
        with Sink(Path(tmp_path) / "p.parquet"):
            raise AppError(1, "the run failed")
    assert list(tmp_path.iterdir()) == []


def test_a_batch_worker_leaving_on_an_interruption_leaves_no_temporary(monkeypatch, tmp_path):
    """The last net: whatever path an interruption took (one landing before a discard could
    start), the worker's exit removes the temporaries it still holds."""
    from asgapp import batch

    from asgpose import atomic

    atomic.discard_live()
    sink = CsvSink(tmp_path / "p.csv")  # staged, never closed nor aborted
    codes = []
    monkeypatch.setattr(batch.os, "_exit", codes.append)
    batch._exit(143)
    assert codes == [143]
    assert list(tmp_path.iterdir()) == []
    assert sink.staged.tmp not in atomic._LIVE


class _WedgedPool:
    """A pool whose ``terminate`` never returns (CPython gh-78178), with one live worker."""

    def __init__(self, worker):
        self._pool = [worker]
        self.released = threading.Event()

    def terminate(self):
        self.released.wait()

    def join(self):
        pass


def _sleeper():
    import time

    time.sleep(60)


def test_a_wedged_pool_terminate_is_cut_short_and_its_worker_killed(tmp_path):
    """asgapp batch's Ctrl-C path: past the timeout, stop_pool kills the workers itself and
    removes the temporaries they could not discard."""
    import multiprocessing as mp
    import time

    from asgapp import batch

    worker = mp.get_context("spawn").Process(target=_sleeper, daemon=True)
    worker.start()
    job = batch.Job(tmp_path / "a.mp4", tmp_path / "a.csv")
    temp = tmp_path / ".a.csv.0123abcd.tmp"
    temp.write_text("partial")
    other = tmp_path / ".b.csv.0123abcd.tmp"  # not this batch's output: kept
    other.write_text("another run")
    pool = _WedgedPool(worker)
    t0 = time.monotonic()
    try:
        assert batch.stop_pool(pool, [job], timeout=0.5) is False
        assert time.monotonic() - t0 < 10
        assert worker.exitcode == -signal.SIGKILL
        assert not temp.exists() and other.exists()
    finally:
        pool.released.set()
        if worker.is_alive():
            worker.kill()


def test_a_pool_that_terminates_is_stopped_cleanly(tmp_path):
    import multiprocessing as mp

    from asgapp import batch

    pool = mp.get_context("spawn").Pool(1)
    assert batch.stop_pool(pool, [], timeout=30) is True
    assert all(p.exitcode is not None for p in pool._pool)
