"""asgexport.confidence: a model's confidence tables from a synthetic val folder, written
atomically into a copy of the file (never over its input unless asked), read back by the
runtime; the quantiles against known answers."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from _asgdata import write_csv_dataset
from asgapp.estimator import CONFIDENCE_KEY, PoseEstimator, empirical_cdf, postprocess
from asgexport import confidence as conf
from asgexport.onnx_meta import read_metadata

from asgpose import crop
from asgpose.datasets import read_dataset
from asgpose.datasets.records import load_image
from tests.app_support import make_standin_model

N = 12


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("conf")
    model = make_standin_model(root / "standin.onnx", input_size=48)
    write_csv_dataset(root / "val", n=N, size=40, seed=3)
    return model, root / "val"


def _scores(model, data):
    """1 - norm and |yaw| of each crop, computed here from the runtime's pieces."""
    est = PoseEstimator(model, threads=1)
    crops = []
    for r in read_dataset(data, "csv"):
        img = load_image(r)
        crops.append(crop.crop(img, crop.box_or_image(r.box, img), est.input_size))
    raw = np.asarray(est.infer(np.stack(crops)), np.float64)  # as postprocess computes
    p = postprocess(raw)
    return 1 - np.linalg.norm(raw, axis=-2).mean(-1), np.abs(p.euler_deg[:, 1]), est, crops


def test_quantile_table_known_answers():
    np.testing.assert_array_equal(conf.quantile_table(np.arange(101.0)[::-1], 101),
                                  np.arange(101.0))
    np.testing.assert_allclose(conf.quantile_table(np.linspace(0, 1, 1001), 5),
                               [0, 0.25, 0.5, 0.75, 1], atol=1e-12)
    # Linear between order statistics: the median of (1, 2, 4, 10) is 3.
    assert conf.quantile_table(np.array([10.0, 1, 4, 2]), 3) == [1.0, 3.0, 10.0]
    # 6 significant digits, nondecreasing.
    q = conf.quantile_table(np.array([1.23456789e-4, 2.0e-4]), 2)
    assert q == [1.23457e-4, 2.0e-4]
    for bad in (np.array([1.0]), np.array([0.0, np.nan])):
        with pytest.raises(conf.ConfidenceError):
            conf.quantile_table(bad, 5)
    with pytest.raises(conf.ConfidenceError):
        conf.quantile_table(np.arange(5.0), 1)


def test_tables_are_written_and_read_back_by_the_runtime(setup, tmp_path):
    """With one quantile per crop, the tables are the sorted scores: each crop of the split
    gets F = its rank / (N - 1), so its confidence is 1 - the mean of its two ranks."""
    model, data = setup
    before = model.read_bytes()
    out = tmp_path / "with_tables.onnx"
    value = conf.add_confidence_tables(model, data, out, k=N, threads=1)
    assert model.read_bytes() == before  # the input is untouched
    meta_in, meta_out = read_metadata(model), read_metadata(out)
    assert {k: v for k, v in meta_out.items() if k != CONFIDENCE_KEY} == meta_in
    stored = json.loads(meta_out[CONFIDENCE_KEY])
    assert stored == value and stored["n"] == N and stored["flip_average"] == 0
    assert stored["source"] == "val (csv)"  # no manifest: the folder's name, no local path
    spread, ayaw, est, crops = _scores(model, data)
    np.testing.assert_allclose(stored["one_minus_norm"], np.sort(spread), rtol=1e-5)
    np.testing.assert_allclose(stored["abs_yaw"], np.sort(ayaw), rtol=1e-5)
    # The graph is the input's: same poses, new confidence.
    a, b = onnx.load(str(model)), onnx.load(str(out))
    assert a.graph.SerializeToString() == b.graph.SerializeToString()
    scored = PoseEstimator(out, threads=1)
    p = postprocess(scored.infer(np.stack(crops)), scored.confidence_quantiles)
    rank = lambda v: np.argsort(np.argsort(v)) / (N - 1)  # noqa: E731
    want = 1 - (rank(spread) + rank(ayaw)) / 2
    # Rounded to 6 digits, a crop's score sits a hair off its own quantile.
    np.testing.assert_allclose(p.confidence, want, atol=1e-3)
    assert np.all((p.confidence >= 0) & (p.confidence <= 1))
    np.testing.assert_allclose(empirical_cdf(spread, scored.confidence_quantiles.one_minus_norm),
                               rank(spread), atol=1e-3)


def test_the_input_is_replaced_only_when_asked(setup, tmp_path):
    model, data = setup
    copy = tmp_path / "m.onnx"
    copy.write_bytes(model.read_bytes())
    with pytest.raises(conf.ConfidenceError, match="--in-place"):
        conf.add_confidence_tables(copy, data, copy, k=5, threads=1)
    assert copy.read_bytes() == model.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]  # no temporary left
    conf.add_confidence_tables(copy, data, copy, k=5, threads=1, in_place=True)
    assert len(json.loads(read_metadata(copy)[CONFIDENCE_KEY])["abs_yaw"]) == 5
    # Again: the key is replaced, not repeated.
    conf.add_confidence_tables(copy, data, copy, k=7, threads=1, in_place=True)
    keys = [p.key for p in onnx.load(str(copy)).metadata_props]
    assert keys.count(CONFIDENCE_KEY) == 1
    assert len(json.loads(read_metadata(copy)[CONFIDENCE_KEY])["abs_yaw"]) == 7


def test_command_line(setup, tmp_path, capsys):
    model, data = setup
    (data / "manifest.json").write_text(json.dumps({"version": "5", "split": "val", "seed": 0}))
    try:
        out = tmp_path / "o.onnx"
        assert conf.main([str(model), "--data", str(data), "--out", str(out), "--threads", "1",
                          "--quantiles", "9"]) == 0
        assert f"{CONFIDENCE_KEY} from {N} crops" in capsys.readouterr().out
        stored = json.loads(read_metadata(out)[CONFIDENCE_KEY])
        assert stored["source"] == "asgpose synth VERSION 5 split val seed 0 (val)"
        assert len(stored["one_minus_norm"]) == 9
    finally:
        (data / "manifest.json").unlink()
    assert conf.main([str(model), "--data", str(tmp_path / "nope"), "--out",
                      str(tmp_path / "x.onnx")]) == 2
    assert "data not found" in capsys.readouterr().err
    assert conf.main([str(tmp_path / "none.onnx"), "--data", str(data), "--out",
                      str(tmp_path / "x.onnx")]) == 2
    assert not (tmp_path / "x.onnx").exists()
