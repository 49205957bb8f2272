"""asgpose.atomic: whole file or the old one, no temporary left behind."""

from __future__ import annotations

import csv
import os

import pytest

from asgpose.atomic import atomic_path, csv_text, write_text_atomic


def test_write_creates_parents_and_replaces(tmp_path):
    p = tmp_path / "a" / "b.json"
    write_text_atomic(p, "one\n")
    write_text_atomic(p, "two\n")
    assert p.read_text() == "two\n"
    assert sorted(x.name for x in p.parent.iterdir()) == ["b.json"]


def test_failure_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["out.txt"]


def test_permissions_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "x", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "x").stat().st_mode & 0o777 == 0o644


def test_csv_text_round_trips(tmp_path):
    rows = [{"a": 1, "b": "x,y"}, {"a": 2, "b": 'q"'}]
    text = csv_text(rows, ["a", "b"])
    assert text.splitlines()[0] == "a,b" and "\r" not in text
    write_text_atomic(tmp_path / "t.csv", text)
    with open(tmp_path / "t.csv", newline="") as f:
        assert list(csv.DictReader(f)) == [{"a": "1", "b": "x,y"}, {"a": "2", "b": 'q"'}]


def test_temp_sibling_commits_on_a_clean_exit_and_discards_on_an_error(tmp_path):
    from asgpose.atomic import TempSibling

    target = tmp_path / "v.avi"
    with TempSibling(target, suffix=".avi") as t:
        # Hidden, next to the target, keeping the suffix (writers pick formats by it).
        assert t.tmp.parent == tmp_path and t.tmp.name.startswith(".v.avi.")
        assert t.tmp.suffix == ".avi" and t.tmp.exists()
        with t.open("wb") as fh:
            fh.write(b"new")
    assert target.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["v.avi"]
    with pytest.raises(RuntimeError), TempSibling(target) as t:
        t.close_fd()
        t.tmp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert target.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["v.avi"]


def test_temp_siblings_of_one_target_never_collide(tmp_path):
    from asgpose.atomic import TempSibling

    a, b = TempSibling(tmp_path / "x"), TempSibling(tmp_path / "x")
    assert a.tmp != b.tmp
    a.discard()
    b.discard()
    b.discard()  # idempotent
    assert list(tmp_path.iterdir()) == []


def test_discard_live_removes_only_what_is_still_staged(tmp_path):
    from asgpose import atomic

    atomic.discard_live()  # whatever earlier tests left registered
    kept = atomic.TempSibling(tmp_path / "kept.csv")
    kept.close_fd()
    kept.commit()
    gone = atomic.TempSibling(tmp_path / "gone.csv")
    gone.discard()
    live = atomic.TempSibling(tmp_path / "live.csv")
    live.close_fd()
    assert live.tmp.exists()
    assert atomic.discard_live() == [live.tmp]
    assert [p.name for p in tmp_path.iterdir()] == ["kept.csv"]
    assert atomic.discard_live() == []
