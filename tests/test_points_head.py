"""The points head for the confidence: the weak-perspective fit against identities, the head's
pieces against known answers, its splice into an ONNX file (the pose outputs unchanged, bit for
bit), and the runtime's three-score confidence and its checks of the file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asgpose import geometry
from asgpose.points_head import (
    MLPWeights,
    fit_member,
    fit_template,
    merge_members,
    mirror_points,
    normalised_points,
)
from tests.conftest import load_script

REPO = Path(__file__).resolve().parents[1]


def _shape(k: int = 21, seed: int = 0) -> np.ndarray:
    X = np.random.default_rng(seed).normal(size=(k, 3))
    return X - X.mean(0)


def _views(X: np.ndarray, n: int, seed: int = 1):
    """Exact scaled orthographic views of ``X``: ``(u (n, K, 2), Q (n, 3, 3), s (n,))``."""
    rng = np.random.default_rng(seed)
    Q = geometry.random_rotations(n, rng)
    s = rng.uniform(0.2, 2.0, n)
    c = rng.uniform(-1, 1, (n, 1, 2))
    return s[:, None, None] * np.einsum("nij,kj->nki", Q[:, :2], X) + c, Q, s


# ------------------------------------------------------------------ the fit


def test_weak_perspective_fit_recovers_an_exact_view():
    X = _shape()
    u, Q, s = _views(X, 20)
    A, s_fit, r = geometry.weak_perspective_fit(u, X)
    np.testing.assert_allclose(A, Q[:, :2], atol=1e-9)
    np.testing.assert_allclose(s_fit, s, rtol=1e-9)
    assert np.abs(r).max() < 1e-9
    np.testing.assert_allclose(geometry.points_residual(u, X), 0.0, atol=1e-9)
    # One face at a time gives the same as the batch.
    np.testing.assert_allclose(geometry.points_residual(u[3], X),
                               geometry.points_residual(u, X)[3], atol=1e-12)


def test_points_residual_is_invariant_to_the_view_and_grows_with_noise():
    X = _shape()
    u, _, _ = _views(X, 1)
    noisy = u[0] + np.random.default_rng(2).normal(scale=0.05, size=u[0].shape)
    r0 = geometry.points_residual(noisy, X)
    assert r0 > 0.01
    # In-plane rotation, scale and shift of the image points move nothing (scale-free).
    a = 0.7
    P = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(geometry.points_residual(3.0 * noisy @ P.T + 5.0, X), r0,
                               rtol=1e-9)
    # Nor does the template's position; its scale is the residual's unit.
    np.testing.assert_allclose(geometry.points_residual(noisy, X + 1.0), r0, rtol=1e-9)
    np.testing.assert_allclose(geometry.points_residual(noisy, 2.5 * X), 2.5 * r0, rtol=1e-9)
    more = u[0] + np.random.default_rng(2).normal(scale=0.2, size=u[0].shape)
    assert geometry.points_residual(more, X) > 2 * r0


def test_fit_template_recovers_the_shape_up_to_scale():
    X = _shape(seed=4)
    u, Q, _ = _views(X, 40, seed=5)
    T, rms = fit_template(u, Q)
    assert rms < 1e-8
    k = (T * X).sum() / (X * X).sum()  # T = k X
    np.testing.assert_allclose(T, k * X, atol=1e-8)


# ------------------------------------------------------------------ the head's pieces


def test_normalised_and_mirrored_points():
    px = np.array([[[0.0, 0.0, 1.0], [31.0, 15.5, 0.0]]])
    np.testing.assert_allclose(normalised_points(px, 32), [[[-31 / 32, -31 / 32],
                                                            [1 - 1 / 32, 0.0]]])
    u = np.random.default_rng(0).uniform(-1, 1, (3, 21, 2))
    np.testing.assert_array_equal(mirror_points(mirror_points(u)), u)
    from asgpose.face_points import AFLW21_NAMES

    m = mirror_points(u)
    i, j = AFLW21_NAMES.index("right_eye_outer"), AFLW21_NAMES.index("left_eye_outer")
    np.testing.assert_array_equal(m[:, j], u[:, i] * [-1, 1])
    tip = AFLW21_NAMES.index("nose_tip")
    np.testing.assert_array_equal(m[:, tip], u[:, tip] * [-1, 1])


def test_merged_members_compute_the_mean_of_the_members():
    rng = np.random.default_rng(1)

    def member(h):
        return MLPWeights(rng.normal(size=(h, 5)), rng.normal(size=h), rng.normal(size=(4, h)),
                          rng.normal(size=4))

    ms = [member(3), member(3), member(3)]
    f = rng.normal(size=(7, 5))
    np.testing.assert_allclose(merge_members(ms)(f), np.mean([m(f) for m in ms], axis=0),
                               atol=1e-12)


def test_fit_member_learns_a_map_and_is_deterministic():
    pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    F = rng.normal(loc=3.0, scale=2.0, size=(1000, 6))  # standardisation is folded in
    W = rng.normal(size=(6, 4))
    Y = np.tanh(F @ W / 6)
    a = fit_member(F, Y, hidden=32, epochs=150, seed=0)
    b = fit_member(F[:50], Y[:50], hidden=32, epochs=1, seed=0)
    np.testing.assert_array_equal(fit_member(F[:50], Y[:50], hidden=32, epochs=1, seed=0).w1,
                                  b.w1)
    err = np.abs(a(F) - Y).mean()
    # A quarter of the error of the best constant (0.08 measured): the folded
    # standardisation computes what the network learnt.
    assert err < 0.25 * np.abs(Y - Y.mean(0)).mean(), err


# ------------------------------------------------------------------ the file


def _standin(size: int):
    return load_script(REPO / "cpp" / "tests" / "make_standin_model.py").build(size)


def _random_head(c: int, hidden: int = 8, seed: int = 0) -> MLPWeights:
    rng = np.random.default_rng(seed)
    return MLPWeights(rng.normal(size=(hidden, c)), rng.normal(size=hidden) * 0.1,
                      rng.normal(size=(42, hidden)) * 0.1, rng.normal(size=42) * 0.1)


def spliced_standin(path: Path, size: int = 32, seed: int = 0) -> tuple[Path, MLPWeights]:
    """The C++ stand-in with a random points head and a random (non-flat) template."""
    onnx = pytest.importorskip("onnx")
    from asgexport.points import features_tensor, splice

    proto = _standin(size)
    head = _random_head(16, seed=seed)
    splice(proto, head, features_tensor(proto.graph), _shape(seed=seed) * 0.3, "test")
    onnx.save(proto, str(path))
    return path, head


def test_splice_keeps_the_pose_outputs_and_adds_the_points(tmp_path):
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from asgexport.points import FeatureRunner

    plain = tmp_path / "plain.onnx"
    onnx.save(_standin(32), str(plain))
    spliced, head = spliced_standin(tmp_path / "points.onnx")
    x = np.random.default_rng(3).normal(size=(5, 3, 32, 32)).astype(np.float32)
    a = ort.InferenceSession(str(plain), providers=["CPUExecutionProvider"])
    b = ort.InferenceSession(str(spliced), providers=["CPUExecutionProvider"])
    m0, s0 = a.run(["matrix", "asg"], {"input": x})
    m1, s1, pts = b.run(["matrix", "asg", "points"], {"input": x})
    np.testing.assert_array_equal(m1, m0)
    np.testing.assert_array_equal(s1, s0)
    runner = FeatureRunner(plain, threads=1)
    feats = runner.session.run([runner.name], {"input": x})[0]
    assert pts.shape == (5, 21, 2)
    np.testing.assert_allclose(pts, head.points(feats), rtol=1e-4, atol=1e-4)


def test_runtime_scores_the_points(tmp_path):
    pytest.importorskip("onnx")
    from asgapp.estimator import PoseEstimator, residual_of

    spliced, head = spliced_standin(tmp_path / "points.onnx")
    est = PoseEstimator(spliced, threads=1, flip_average=True)
    assert est.points_template.shape == (21, 3)
    crops = np.random.default_rng(4).integers(0, 255, (4, 32, 32, 3), np.uint8)
    raw, res = est.infer_scores(crops)
    plain = PoseEstimator(spliced, threads=1, flip_average=True)
    np.testing.assert_array_equal(raw, plain.infer(crops))
    x = est.to_input(crops)
    pts = est.session.run(["points"], {"input": np.concatenate([x, x[..., ::-1]])})[0]
    want = 0.5 * (geometry.points_residual(pts[:4], est.points_template)
                  + geometry.points_residual(pts[4:], est.points_template))
    np.testing.assert_allclose(res, want, rtol=1e-12)
    np.testing.assert_allclose(residual_of(pts[:4], est.points_template, pts[4:]), want)
    assert np.all(res > 0)
    # Without flip averaging: the crop's own residual.
    one = PoseEstimator(spliced, threads=1, flip_average=False)
    np.testing.assert_allclose(one.infer_scores(crops)[1],
                               geometry.points_residual(pts[:4], est.points_template),
                               rtol=1e-12)


def test_confidence_of_three_tables_known_answers():
    from asgapp.estimator import ConfidenceQuantiles, confidence_of

    q = ConfidenceQuantiles(np.array([0.0, 1.0]), np.array([0.0, 90.0]), np.array([0.0, 0.5]))
    M = np.eye(3)[None] * 0.6  # norm 0.6: 1 - norm = 0.4
    got = confidence_of(M, np.array([-45.0]), q, np.array([0.1]))
    np.testing.assert_allclose(got, [1 - (0.4 + 0.5 + 0.2) / 3], atol=1e-12)
    two = ConfidenceQuantiles(q.one_minus_norm, q.abs_yaw)
    np.testing.assert_allclose(confidence_of(M, np.array([-45.0]), two), [1 - 0.9 / 2])
    with pytest.raises(ValueError, match="points_residual"):
        confidence_of(M, np.array([0.0]), q)


BAD_TEMPLATES = [
    "not json", "[1, 2, 3]", '{"xyz": 1}', '{"xyz": [0, 0, 0, 1, 1, 1]}',
    '{"xyz": [' + ",".join(["1"] * 13) + "]}",
    '{"xyz": [' + ",".join(["1"] * 11 + ["true"]) + "]}",
    '{"xyz": [' + ",".join(["1"] * 11 + ["NaN"]) + "]}",
    # Twelve numbers, four points, all in the plane z = 0.
    '{"xyz": [0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0]}',
]


def test_bad_templates_are_model_errors():
    from asgapp.errors import AppError, ExitCode
    from asgapp.estimator import TEMPLATE_KEY, points_template_from_metadata

    good = {TEMPLATE_KEY: json.dumps({"xyz": list(_shape(4).reshape(-1))})}
    assert points_template_from_metadata(good).shape == (4, 3)
    assert points_template_from_metadata({}) is None
    for bad in BAD_TEMPLATES:
        with pytest.raises(AppError) as e:
            points_template_from_metadata({TEMPLATE_KEY: bad}, "m.onnx")
        assert e.value.code == ExitCode.MODEL_INVALID and TEMPLATE_KEY in e.value.message, bad


def test_inconsistent_files_are_model_errors(tmp_path):
    onnx = pytest.importorskip("onnx")
    from asgapp.errors import AppError, ExitCode
    from asgapp.estimator import CONFIDENCE_KEY, TEMPLATE_KEY, PoseEstimator
    from asgexport.onnx_meta import set_metadata

    # A template without the output.
    proto = _standin(32)
    set_metadata(proto, {TEMPLATE_KEY: json.dumps({"xyz": list(_shape().reshape(-1))})})
    onnx.save(proto, str(tmp_path / "a.onnx"))
    # A residual table without the template.
    proto = _standin(32)
    set_metadata(proto, {CONFIDENCE_KEY: json.dumps({"one_minus_norm": [0, 1],
                                                     "abs_yaw": [0, 1],
                                                     "points_residual": [0, 1]})})
    onnx.save(proto, str(tmp_path / "b.onnx"))
    for name, words in (("a.onnx", "no output 'points'"), ("b.onnx", "points_residual")):
        with pytest.raises(AppError) as e:
            PoseEstimator(tmp_path / name, threads=1)
        assert e.value.code == ExitCode.MODEL_INVALID and words in e.value.message


def _procedural(out: Path, n: int, split: str, size: int) -> Path:
    r = subprocess.run([sys.executable, "-m", "asgpose.cli", "synth", "--n", str(n), "--out",
                        str(out), "--procedural", "--size", str(size), "--split", split,
                        "--seed", "3"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def test_add_points_head_end_to_end(tmp_path):
    """The tool on procedural renders: the pose outputs unchanged, the template and the third
    table written, the table being the quantiles of the runtime's own residuals."""
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("torch")
    from asgapp.estimator import PoseEstimator
    from asgexport.points import PointsError, add_points_head, read_renders

    plain = tmp_path / "plain.onnx"
    onnx.save(_standin(32), str(plain))
    train = _procedural(tmp_path / "train", 40, "train", 32)
    val = _procedural(tmp_path / "val", 24, "val", 32)
    out = tmp_path / "out.onnx"
    got = add_points_head(plain, [train], val, out, hidden=8, members=2, epochs=2,
                          threads=1, log=lambda _: None)
    assert got["renders"] == 40 and got["members"] == 2
    est = PoseEstimator(out, threads=1)
    base = PoseEstimator(plain, threads=1)
    q = est.confidence_quantiles
    assert q is not None and len(q.points_residual) == 101
    _, crops, _ = read_renders(val, 32)
    raw, res = est.infer_scores(crops)
    np.testing.assert_array_equal(raw, base.infer(crops))
    np.testing.assert_allclose(q.points_residual[[0, 50, 100]],
                               np.quantile(res, [0, 0.5, 1]), rtol=1e-5)
    with pytest.raises(PointsError, match="input model"):
        add_points_head(plain, [train], val, plain, log=lambda _: None)
    with pytest.raises(PointsError, match="one of the --train"):
        add_points_head(plain, [train], train, out, log=lambda _: None)
    r = subprocess.run([sys.executable, "-m", "asgexport.points", str(plain), "--train",
                        str(tmp_path / "missing"), "--data", str(val), "--out",
                        str(tmp_path / "x.onnx")], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not found" in r.stderr
