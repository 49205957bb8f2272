"""Pose model wrapper: metadata, batching, post-processing, wrong models."""

from __future__ import annotations

import numpy as np
import pytest
from asgapp.errors import AppError, ExitCode
from asgapp.estimator import (
    ConfidenceQuantiles,
    PoseEstimator,
    confidence_of,
    confidence_quantiles_from_metadata,
    empirical_cdf,
    postprocess,
)

from asgpose import crop, geometry
from tests.app_support import make_standin_model


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return make_standin_model(tmp_path_factory.mktemp("m") / "standin.onnx", input_size=48)


def test_postprocess_confidence_is_mean_column_norm():
    R = geometry.euler_deg_to_matrix([10.0, 20.0, -5.0])
    M = R * np.array([0.9, 0.6, 0.3])  # columns shrunk: mean resultant lengths
    p = postprocess(M[None])
    assert np.allclose(p.R[0], R, atol=1e-9)
    assert p.confidence[0] == pytest.approx(0.6)
    assert np.allclose(p.euler_deg[0], [10.0, 20.0, -5.0])


def test_reads_metadata_and_batches(model):
    est = PoseEstimator(model, threads=1)
    assert est.input_size == 48 and est.spec.color_order == "rgb"
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
    boxes = np.array([[10, 10, 60, 70], [150, 40, 220, 120], [250, 150, 320, 230]], float)
    batched = est.estimate(img, boxes)
    for k, b in enumerate(boxes):
        one = est.estimate(img, b[None])
        assert np.allclose(one.R[0], batched.R[k], atol=1e-5)
    assert not np.allclose(batched.R[0], batched.R[1])
    # The crop is the calibrated framing of the detection box.
    c = est.crops(img, boxes[:1])[0]
    assert np.array_equal(c, crop.crop(img, crop.crop_box_from_detection(boxes[0]), 48))
    assert est.estimate(img, np.zeros((0, 4))).R.shape == (0, 3, 3)


def test_fixed_batch_model_runs_face_by_face(tmp_path):
    est = PoseEstimator(make_standin_model(tmp_path / "b1.onnx", fixed_batch=True), threads=1)
    img = np.full((100, 100, 3), 128, np.uint8)
    assert est.estimate(img, np.array([[0, 0, 50, 50], [40, 40, 90, 90]], float)).R.shape == \
        (2, 3, 3)


def test_wrong_models_are_rejected(tmp_path):
    with pytest.raises(AppError) as e:
        PoseEstimator(make_standin_model(tmp_path / "w.onnx", output_name="pose"))
    assert e.value.code == ExitCode.MODEL_INVALID and "'matrix'" in e.value.message
    (tmp_path / "x.onnx").write_bytes(b"junk")
    with pytest.raises(AppError) as e:
        PoseEstimator(tmp_path / "x.onnx")
    assert e.value.code == ExitCode.MODEL_INVALID
    # The YuNet detector is ONNX but not a pose model.
    from asgapp.detector import default_yunet_path

    with pytest.raises(AppError) as e:
        PoseEstimator(default_yunet_path())
    assert e.value.code == ExitCode.MODEL_INVALID


def test_flip_average_runs_the_mirrored_crop(model):
    """--flip-average: the raw output is (M + F M' F) / 2 of the crop and its mirror; on a
    mirror-symmetric crop the averaged yaw and roll are exactly 0 whatever the model says."""
    plain = PoseEstimator(model, threads=1)
    flip = PoseEstimator(model, threads=1, flip_average=True)
    rng = np.random.default_rng(1)
    crops = rng.integers(0, 255, (3, 48, 48, 3), dtype=np.uint8)
    want = geometry.flip_average(plain.infer(crops), plain.infer(crops[:, :, ::-1]))
    np.testing.assert_allclose(flip.infer(crops), want, atol=1e-6)
    sym = crops.copy()
    sym[:, :, 24:] = crops[:, :, :24][:, :, ::-1]
    p = postprocess(flip.infer(sym))
    assert np.abs(p.euler_deg[:, 1:]).max() < 1e-4
    assert np.abs(postprocess(plain.infer(sym)).euler_deg[:, 1:]).max() > 1e-2


def test_flip_average_default_comes_from_the_model(model, tmp_path):
    """asgpose.flip_average = 1 makes flip averaging the default; a flag overrides it either
    way; absent (the stand-in) or 0 means off; any other value is a model error."""
    flip_model = make_standin_model(tmp_path / "flip.onnx", input_size=48,
                                    metadata_extra={"asgpose.flip_average": "1"})
    rng = np.random.default_rng(2)
    crops = rng.integers(0, 255, (2, 48, 48, 3), dtype=np.uint8)
    plain = PoseEstimator(model, threads=1)
    assert not plain.flip_average
    by_default = PoseEstimator(flip_model, threads=1)
    assert by_default.flip_average
    want = geometry.flip_average(plain.infer(crops), plain.infer(crops[:, :, ::-1]))
    np.testing.assert_allclose(by_default.infer(crops), want, atol=1e-6)
    off = PoseEstimator(flip_model, threads=1, flip_average=False)
    np.testing.assert_allclose(off.infer(crops), plain.infer(crops), atol=1e-6)
    assert PoseEstimator(model, threads=1, flip_average=True).flip_average
    bad = make_standin_model(tmp_path / "bad.onnx", input_size=48,
                             metadata_extra={"asgpose.flip_average": "yes"})
    with pytest.raises(AppError) as e:
        PoseEstimator(bad)
    assert e.value.code == ExitCode.MODEL_INVALID and "flip_average" in str(e.value)


def _quantised(src, out, fmt: str):
    """The stand-in through onnxruntime.quantization: static QDQ or QOperator (calibrated on
    random crops, preprocessed as the runtime does), or dynamic."""
    q = pytest.importorskip("onnxruntime.quantization")
    pytest.importorskip("onnx")
    if fmt == "dynamic":
        q.quantize_dynamic(str(src), str(out), weight_type=q.QuantType.QInt8)
        return out

    class Reader(q.CalibrationDataReader):
        def __init__(self):
            rng = np.random.default_rng(0)
            est = PoseEstimator(src, threads=1)
            self.it = iter([{"input": est.to_input(rng.integers(0, 255, (8, 48, 48, 3),
                                                                dtype=np.uint8))}
                            for _ in range(2)])

        def get_next(self):
            return next(self.it, None)

    q.quantize_static(str(src), str(out), Reader(), quant_format=getattr(q.QuantFormat, fmt),
                      per_channel=False, weight_type=q.QuantType.QInt8,
                      activation_type=q.QuantType.QUInt8)
    return out


@pytest.mark.parametrize("fmt", ["QDQ", "QOperator", "dynamic"])
def test_quantised_models_with_the_contract_run(model, tmp_path, fmt):
    """int8 files from onnxruntime.quantization keep the float input and outputs and the
    metadata: the estimator runs them as the float model. A dynamic one runs crop by crop,
    so that a face's pose does not depend on the other faces of its batch."""
    est = PoseEstimator(_quantised(model, tmp_path / f"{fmt}.onnx", fmt), threads=1)
    ref = PoseEstimator(model, threads=1)
    assert est.quantization == fmt and ref.quantization is None
    assert est.input_size == 48 and est.max_batch == (1 if fmt == "dynamic" else 0)
    rng = np.random.default_rng(2)
    img = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
    # Crops inside the image: black borders are outside what the calibration saw.
    boxes = np.array([[60, 60, 110, 120], [150, 40, 220, 120]], float)
    got = est.estimate(img, boxes)
    assert np.allclose(got.R @ got.R.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    # int8 of the stand-in: near the float poses (about 1 degree here), not equal.
    assert np.abs(got.euler_deg - ref.estimate(img, boxes).euler_deg).max() < 5
    one = est.estimate(img, boxes[1:])
    np.testing.assert_allclose(one.R[0], got.R[1], atol=1e-6)


def test_non_float_inputs_are_refused(tmp_path):
    """A float16 (or uint8) input is not the contract: exit code 7 with the reason."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    from asgpose.preprocess import metadata

    nodes = [helper.make_node("ReduceMean", ["input"], ["m"], axes=[2, 3], keepdims=0),
             helper.make_node("Cast", ["m"], ["mf"], to=TensorProto.FLOAT),
             helper.make_node("Unsqueeze", ["mf", "ax"], ["u"]),
             helper.make_node("MatMul", ["u", "ones"], ["matrix"])]
    graph = helper.make_graph(
        nodes, "fp16", [helper.make_tensor_value_info("input", TensorProto.FLOAT16,
                                                      ["B", 3, 48, 48])],
        [helper.make_tensor_value_info("matrix", TensorProto.FLOAT, ["B", 3, 3])],
        [numpy_helper.from_array(np.array([2], np.int64), "ax"),
         numpy_helper.from_array(np.ones((1, 3), np.float32), "ones")])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in metadata(48).items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(tmp_path / "fp16.onnx"))
    with pytest.raises(AppError) as e:
        PoseEstimator(tmp_path / "fp16.onnx")
    assert e.value.code == ExitCode.MODEL_INVALID
    assert "input 'input' must be float32 (tensor(float)), not tensor(float16)" in e.value.message


def test_session_options_are_settable(model):
    import onnxruntime as ort
    from asgapp.ortsession import OPT_LEVELS, opt_level, session_options

    for name, member in OPT_LEVELS.items():
        if hasattr(ort.GraphOptimizationLevel, member):
            assert opt_level(name) == getattr(ort.GraphOptimizationLevel, member)
    opts = session_options(2, spinning=True, optimization="basic")
    assert opts.intra_op_num_threads == 2
    assert opts.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "1"
    assert session_options().get_session_config_entry("session.intra_op.allow_spinning") == "0"
    with pytest.raises(AppError) as e:
        opt_level("fastest")
    assert e.value.code == ExitCode.USAGE
    # Every level gives the same poses (the optimisations are exact rewrites here).
    rng = np.random.default_rng(3)
    crops = rng.integers(0, 255, (2, 48, 48, 3), dtype=np.uint8)
    want = PoseEstimator(model, threads=1).infer(crops)
    for name in ("disable", "extended"):
        got = PoseEstimator(model, threads=1, optimization=name, spinning=True).infer(crops)
        np.testing.assert_allclose(got, want, atol=1e-5)


# ------------------------------------------------------------------ confidence


def test_empirical_cdf_known_answers():
    """Linear between the quantiles (a uniform's table gives x itself), clamped outside, the
    middle of the probabilities on a run of equal quantiles, NaN kept; cpp/tests/test_core.cpp
    checks the same answers."""
    lin = np.linspace(0.0, 1.0, 11)
    x = np.array([0.0, 0.05, 0.1, 0.37, 0.5, 0.999, 1.0])
    np.testing.assert_allclose(empirical_cdf(x, lin), x, atol=1e-12)
    assert empirical_cdf(-3.0, lin) == 0.0 and empirical_cdf(7.0, lin) == 1.0
    assert np.isnan(empirical_cdf(np.nan, lin))
    uneven = np.array([0.0, 1.0, 5.0])  # probabilities 0, 1/2, 1
    np.testing.assert_allclose(empirical_cdf([0.5, 3.0], uneven), [0.25, 0.75])
    ties = np.array([0.0, 1.0, 1.0, 1.0, 2.0])  # probabilities 0, .25, .5, .75, 1
    np.testing.assert_allclose(empirical_cdf([1.0, 0.5, 1.5], ties), [0.5, 0.125, 0.875])
    np.testing.assert_array_equal(empirical_cdf([2.9, 3.0, 3.1], [3.0, 3.0]), [0.0, 0.5, 1.0])
    sweep = empirical_cdf(np.linspace(-1, 3, 401), ties)
    assert np.all(np.diff(sweep) >= 0) and sweep.min() == 0 and sweep.max() == 1
    assert empirical_cdf(np.zeros((2, 3)), lin).shape == (2, 3)


def test_confidence_of_uses_the_tables_or_the_norm():
    R = geometry.euler_deg_to_matrix([0.0, 30.0, 0.0])
    M = (R * np.array([0.5, 0.9, 1.0]))[None]  # column norms 0.5, 0.9, 1: norm 0.8
    assert confidence_of(M, np.array([30.0]), None)[0] == pytest.approx(0.8)
    q = ConfidenceQuantiles(np.array([0.0, 0.4]), np.array([0.0, 60.0, 90.0]))
    # 1 - norm = 0.2: F = 0.5; |yaw| 30: F = 0.25; |yaw| 95: above the table, F = 1.
    np.testing.assert_allclose(confidence_of(np.repeat(M, 2, 0), np.array([-30.0, 95.0]), q),
                               [1 - (0.5 + 0.25) / 2, 1 - (0.5 + 1.0) / 2])
    p = postprocess(M, q)
    assert p.euler_deg[0, 1] == pytest.approx(30.0)
    assert p.confidence[0] == pytest.approx(1 - (0.5 + 0.25) / 2)


def _quantiles_meta(value: str) -> dict[str, str]:
    return {"asgpose.confidence_quantiles": value}


GOOD_TABLES = ('{"one_minus_norm": [0, 1e-3, 2.5E-3], "abs_yaw": [-0.0, 10, 80.5], '
               '"source": "val \\"v5\\" \\u00e9", "n": 2000, "x": {"y": [true, null, {}]}}')
BAD_TABLES = [
    "not json", "[0, 1]", '{"abs_yaw": [0, 1]}', '{"one_minus_norm": [0, 1]}',
    '{"one_minus_norm": [0], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [1, 0], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, NaN], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, 1e400], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, true], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, "1"], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": 0.5, "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1],}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1]} x',
    '{"one_minus_norm": [0, 01], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, .5], "abs_yaw": [0, 1]}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1], "s": "\\x"}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1]',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1], "points_residual": [1, 0]}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1], "points_residual": null}',
    '{"one_minus_norm": [0, 1], "abs_yaw": [0, 1], "points_residual": [0]}',
]


def test_confidence_quantiles_metadata():
    """Absent or empty: None (the mean column norm); the tables of a good value (the last of
    a duplicated key, other keys ignored); every malformed value a model error. The same
    cases as cpp/tests/test_core.cpp."""
    assert confidence_quantiles_from_metadata({}) is None
    assert confidence_quantiles_from_metadata(_quantiles_meta("")) is None
    q = confidence_quantiles_from_metadata(_quantiles_meta(GOOD_TABLES))
    np.testing.assert_array_equal(q.one_minus_norm, [0, 1e-3, 2.5e-3])
    np.testing.assert_array_equal(q.abs_yaw, [0, 10, 80.5])
    dup = '{"one_minus_norm": [5], "abs_yaw": [0, 1], "one_minus_norm": [0, 2]}'
    assert confidence_quantiles_from_metadata(_quantiles_meta(dup)).one_minus_norm[1] == 2.0
    for bad in BAD_TABLES:
        with pytest.raises(AppError) as e:
            confidence_quantiles_from_metadata(_quantiles_meta(bad), "m.onnx")
        assert e.value.code == ExitCode.MODEL_INVALID, bad
        assert "asgpose.confidence_quantiles" in e.value.message, bad


def test_estimator_confidence_comes_from_the_file(model, tmp_path):
    """A file with tables scores faces by them; without, the mean column norm; a bad value
    refuses the model at load time."""
    # The stand-in's raw columns are not unit-bounded (norms about 2): a wide norm table.
    value = '{"one_minus_norm": [-10, 10], "abs_yaw": [0, 90]}'
    with_tables = make_standin_model(tmp_path / "q.onnx", input_size=48,
                                     metadata_extra=_quantiles_meta(value))
    rng = np.random.default_rng(4)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    boxes = np.array([[10, 10, 60, 70], [80, 30, 150, 110]], float)
    plain = PoseEstimator(model, threads=1)
    scored = PoseEstimator(with_tables, threads=1)
    assert plain.confidence_quantiles is None and scored.confidence_quantiles is not None
    a, b = plain.estimate(img, boxes), scored.estimate(img, boxes)
    np.testing.assert_allclose(a.R, b.R, atol=1e-9)
    raw = plain.infer(plain.crops(img, boxes))
    np.testing.assert_allclose(a.confidence, np.linalg.norm(raw, axis=-2).mean(-1))
    # Linear tables: F_n(1 - norm) = (11 - norm) / 20, F_y(|yaw|) = |yaw| / 90.
    assert np.all((a.confidence > 1) & (a.confidence < 11))
    want = 1 - ((11 - a.confidence) / 20 + np.abs(a.euler_deg[:, 1]) / 90) / 2
    np.testing.assert_allclose(b.confidence, want, atol=1e-12)
    bad = make_standin_model(tmp_path / "bad.onnx", input_size=48,
                             metadata_extra=_quantiles_meta(BAD_TABLES[5]))
    with pytest.raises(AppError) as e:
        PoseEstimator(bad)
    assert e.value.code == ExitCode.MODEL_INVALID and "nondecreasing" in e.value.message
