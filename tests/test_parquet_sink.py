"""The Parquet poses table (``asgapp.sinks.ParquetSink``, ``--format parquet``): the CSV's
columns, types and values, row groups, and the CSV sink's commit / discard / partial policy.

Skips, with the reason, where the ``[parquet]`` extra (pyarrow) is not installed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from asgapp.errors import ExitCode, Interrupted
from asgapp.results import FrameResult
from asgapp.sinks import COLUMNS, SCHEMA_VERSION, CsvSink, ParquetSink, count_frames_faces

from tests.app_support import REPO, run_cli, write_video
from tests.test_app_cli import assert_one_line_error

pa = pytest.importorskip("pyarrow", reason='needs the [parquet] extra: pip install '
                                           '"asgpose[parquet]"')
pq = pytest.importorskip("pyarrow.parquet")
pa_csv = pytest.importorskip("pyarrow.csv")


def _frame(index: int, t: float, k: int, landmarks: bool = True) -> FrameResult:
    """A frame with ``k`` faces; face 0 has known angles (yaw -10.00049, pitch 1.23456)."""
    rng = np.random.default_rng(index)
    boxes = np.array([[10.0 + 50 * j, 20.0, 50.0 + 50 * j, 70.123] for j in range(k)])
    euler = rng.uniform(-40, 40, (k, 3))
    if k:
        euler[0] = (1.23456, -10.00049, 0.5)
    return FrameResult(
        index=index, time_s=t, face_ids=np.arange(k) + 1, boxes=boxes.reshape(k, 4),
        det_scores=rng.uniform(0.6, 1, k), R=np.tile(np.eye(3), (k, 1, 1)),
        euler_deg=euler.reshape(k, 3), confidence=rng.uniform(0, 1, k),
        landmarks=rng.uniform(0, 300, (k, 5, 2)) if landmarks else None,
        position=rng.uniform(-1, 2, (k, 3)))


FRAMES = [_frame(0, 0.123456, 2), _frame(1, 0.2, 0), _frame(2, 0.3, 1, landmarks=False),
          _frame(3, 0.4, 3)]
ROWS = 2 + 1 + 1 + 3  # a frame without faces is one row


def _write(sink_cls, path: Path, frames=FRAMES, **kw) -> Path:
    with sink_cls(path, **kw) as sink:
        for f in frames:
            sink.write(f)
    return path


def _csv_as_table(path: Path, schema) -> pa.Table:
    """The CSV read by pyarrow with the Parquet schema's types; only empty fields are null
    (the CSV's ``nan`` is a number)."""
    return pa_csv.read_csv(path, convert_options=pa_csv.ConvertOptions(
        column_types=schema, null_values=[""], strings_can_be_null=False))


def _same(a, b) -> bool:
    return (a is None and b is None) or a == b or (
        isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _same_tables(a: pa.Table, b: pa.Table) -> bool:
    """Same column names, types and values, NaN equal to NaN (``Table.equals`` says NaN !=
    NaN); nullability and metadata are not compared (a CSV reader declares neither)."""
    return [(f.name, f.type) for f in a.schema] == [(f.name, f.type) for f in b.schema] and all(
        all(_same(x, y) for x, y in zip(a.column(c).to_pylist(), b.column(c).to_pylist(),
                                        strict=True)) for c in a.schema.names)


def test_schema_is_the_csv_columns_with_their_types(tmp_path):
    table = pq.read_table(_write(ParquetSink, tmp_path / "p.parquet"))
    assert tuple(table.schema.names) == COLUMNS
    types = {f.name: f.type for f in table.schema}
    assert types["frame"] == pa.int64() and types["face_id"] == pa.int64()
    assert {c for c, t in types.items() if t == pa.float64()} == set(COLUMNS) - {"frame",
                                                                                 "face_id"}
    nullable = {f.name for f in table.schema if f.nullable}
    assert nullable == set(COLUMNS) - {"frame", "time_s"}
    assert table.schema.metadata[b"asgapp.schema_version"] == str(SCHEMA_VERSION).encode()


def test_parquet_holds_the_csv_values(tmp_path):
    csv_path = _write(CsvSink, tmp_path / "p.csv")
    parquet = pq.read_table(_write(ParquetSink, tmp_path / "p.parquet", row_group_rows=3))
    from_csv = _csv_as_table(csv_path, parquet.schema)
    assert len(parquet) == len(from_csv) == ROWS
    assert _same_tables(parquet, from_csv)
    rows = parquet.to_pylist()
    # Known answers: the CSV's rounding (time %.4f, angles %.3f, boxes %.2f) ...
    assert rows[0]["time_s"] == 0.1235 and rows[0]["yaw"] == -10.0
    assert rows[0]["pitch"] == 1.235 and rows[0]["h"] == 50.12
    assert [r["frame"] for r in rows] == [0, 0, 1, 2, 3, 3, 3]
    assert [r["face_id"] for r in rows] == [1, 2, None, 1, 1, 2, 3]
    # ... a frame without faces: frame and time, every other field null ...
    assert rows[2]["time_s"] == 0.2
    assert all(rows[2][c] is None for c in COLUMNS[2:])
    # ... and a face without landmarks: NaN (the CSV's "nan"), not null.
    assert math.isnan(rows[3]["reye_x"]) and rows[3]["yaw"] is not None


def test_row_groups_hold_whole_frames_and_the_same_rows(tmp_path):
    one = pq.ParquetFile(_write(ParquetSink, tmp_path / "a.parquet"))
    many = pq.ParquetFile(_write(ParquetSink, tmp_path / "b.parquet", row_group_rows=2))
    assert one.metadata.num_row_groups == 1
    # A group is written once it has 2 rows or more, after a whole frame: 2 | 1+1 | 3.
    assert [many.metadata.row_group(k).num_rows for k in range(many.metadata.num_row_groups)] \
        == [2, 2, 3]
    assert _same_tables(one.read(), many.read())


def test_the_sink_commits_discards_and_keeps_partials_like_the_csv(tmp_path):
    # An error: nothing, no temporary file.
    with pytest.raises(ValueError), ParquetSink(tmp_path / "e.parquet") as sink:
        sink.write(FRAMES[0])
        raise ValueError("boom")
    # An interruption: the finished frames with partial=True, nothing without.
    for partial in (True, False):
        with pytest.raises(Interrupted), ParquetSink(tmp_path / f"i{partial}.parquet",
                                                     partial=partial) as sink:
            for f in FRAMES[:2]:
                sink.write(f)
            raise Interrupted(2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["iTrue.parquet"]
    assert pq.read_table(tmp_path / "iTrue.parquet").column("frame").to_pylist() == [0, 0, 1]
    # A failing last check before the rename discards the file (a batch worker's parent).
    def refuse() -> None:
        raise Interrupted(15)

    with pytest.raises(Interrupted):
        _write(ParquetSink, tmp_path / "c.parquet", before_commit=refuse)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["iTrue.parquet"]


def test_counts_of_a_finished_table_agree_between_formats(tmp_path):
    expected = (len(FRAMES), sum(len(f) for f in FRAMES))
    assert expected == (4, 6)
    assert count_frames_faces(_write(CsvSink, tmp_path / "p.csv")) == expected
    assert count_frames_faces(_write(ParquetSink, tmp_path / "p.parquet")) == expected


@pytest.mark.slow
def test_video_writes_parquet_by_its_suffix(model, tmp_path):
    import cv2

    cap = cv2.VideoCapture(str(REPO / "samples" / "synth_clip.mp4"))
    frames = [cv2.resize(cap.read()[1], (320, 240)) for _ in range(6)]
    clip = write_video(tmp_path / "clip.avi", frames, fps=10.0)
    for out in ("p.csv", "p.parquet"):
        p = run_cli("video", str(clip), "--out", str(tmp_path / out), "--model", str(model),
                    "--det-size", "320")
        assert p.returncode == 0, p.stderr
    parquet = pq.read_table(tmp_path / "p.parquet")
    assert parquet.column("face_id").null_count < len(parquet)  # faces were found
    from_csv = _csv_as_table(tmp_path / "p.csv", parquet.schema)
    assert _same_tables(parquet, from_csv)


def test_parquet_needs_an_output_file(model, noise_video):
    p = run_cli("video", str(noise_video), "--model", str(model), "--format", "parquet")
    assert_one_line_error(p, ExitCode.USAGE)
    assert "needs --out" in p.stderr and p.stdout == ""
