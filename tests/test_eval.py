"""Evaluation: figures on known answers, checkpoint vs ONNX agreement, bad input handling."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _asgdata import write_csv_dataset, write_yaw_dataset
from typer.testing import CliRunner

from asgpose import evaluate, geometry
from asgpose.cli import app
from asgpose.models.base import PoseModel

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
#: The oracle's constant prediction (pitch, yaw, roll) and its matrix scale (= confidence).
P0 = np.array([4.0, 20.0, -6.0])
SCALE = 0.9


class ConstantModel(PoseModel):
    """Predicts ``SCALE * R(P0)`` for every image: every error is known in advance."""

    def __init__(self, input_size: int = 32):
        super().__init__()
        self.config = {"name": "constant", "input_size": input_size}
        self.register_buffer("m0", torch.tensor(SCALE * geometry.euler_deg_to_matrix(P0),
                                                dtype=torch.float32))

    def forward(self, x):
        return {"matrix": self.m0.expand(x.shape[0], 3, 3) + 0.0 * x.mean()}


@pytest.fixture(scope="module")
def csv_data(tmp_path_factory) -> tuple[Path, np.ndarray]:
    root = tmp_path_factory.mktemp("evaldata")
    angles = write_csv_dataset(root / "set", n=8, seed=2, with_box=True)
    return root / "set", angles


@pytest.fixture(scope="module")
def oracle_onnx(tmp_path_factory) -> Path:
    from asgexport.onnx_export import export_onnx

    return export_onnx(ConstantModel(), tmp_path_factory.mktemp("oracle") / "const.onnx")


def _expected_bins(abs_yaw: np.ndarray, err: np.ndarray) -> dict[str, tuple[int, float]]:
    out = {}
    for name, lo, hi in (("0-30", 0, 30), ("30-60", 30, 60), ("60-99", 60, 99.0001)):
        m = (abs_yaw >= lo) & (abs_yaw < hi)
        out[name] = (int(m.sum()), float(err[m].mean()) if m.any() else None)
    return out


def test_oracle_figures_json_and_per_image(csv_data, oracle_onnx, tmp_path):
    root, angles = csv_data
    r = CliRunner().invoke(app, ["eval", "--data", str(root), "--format", "csv", "--model",
                                 str(oracle_onnx), "--json", str(tmp_path / "e.json"),
                                 "--per-image", str(tmp_path / "e.csv"), "--no-progress"])
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "e.json").read_text())
    assert {"n", "mae", "pitch", "yaw", "roll", "maev", "bins", "crop"} <= set(res)
    err = np.abs(angles - P0)  # the labels' own angles: |yaw| < 90, so no wrap-around
    assert res["n"] == 8 and res["crop"] == "landmarks" and res["input_size"] == 32
    for k, name in enumerate(("pitch", "yaw", "roll")):
        assert res[name] == pytest.approx(err[:, k].mean(), abs=1e-4)
    assert res["mae"] == pytest.approx(err.mean(), abs=1e-4)
    assert res["yaw_median"] == pytest.approx(np.median(err[:, 1]), abs=1e-4)
    # maev: mean angle between corresponding columns of R(P0) and R(true).
    R0, Rt = geometry.euler_deg_to_matrix(P0), geometry.euler_deg_to_matrix(angles)
    cos = np.clip(np.einsum("ij,nij->nj", R0, Rt), -1, 1)
    assert res["maev"] == pytest.approx(np.degrees(np.arccos(cos)).mean(), abs=1e-4)
    for name, (n, mae) in _expected_bins(np.abs(angles[:, 1]), err.mean(axis=1)).items():
        assert res["bins"][name]["n"] == n
        assert res["bins"][name]["mae"] == pytest.approx(mae, abs=1e-4)
    rows = list(csv.DictReader(open(tmp_path / "e.csv")))
    assert len(rows) == 8
    assert float(rows[0]["pred_yaw"]) == pytest.approx(P0[1], abs=1e-3)
    assert float(rows[0]["true_yaw"]) == pytest.approx(angles[0, 1], abs=1e-3)
    assert float(rows[3]["err_roll"]) == pytest.approx(err[3, 2], abs=1e-3)
    assert float(rows[0]["confidence"]) == pytest.approx(SCALE, abs=1e-4)


def test_flip_average_mirrors_the_prediction(csv_data, oracle_onnx, tmp_path):
    """--flip-average on a model that ignores its input: (R(P0) + F R(P0) F) / 2 has only
    the pitch of P0 left, so every image gets yaw = roll = 0 and pitch P0's."""
    root, _ = csv_data
    r = CliRunner().invoke(app, ["eval", "--data", str(root), "--format", "csv", "--model",
                                 str(oracle_onnx), "--flip-average", "--per-image",
                                 str(tmp_path / "f.csv"), "--no-progress"])
    assert r.exit_code == 0, r.output
    want = geometry.matrix_to_euler_deg(geometry.nearest_rotation(geometry.flip_average(
        geometry.euler_deg_to_matrix(P0), geometry.euler_deg_to_matrix(P0))))
    assert abs(want[1]) < 1e-9 and abs(want[2]) < 1e-9
    for row in csv.DictReader(open(tmp_path / "f.csv")):
        assert float(row["pred_yaw"]) == pytest.approx(0.0, abs=1e-3)
        assert float(row["pred_roll"]) == pytest.approx(0.0, abs=1e-3)
        assert float(row["pred_pitch"]) == pytest.approx(want[0], abs=1e-3)


def test_flip_average_default_follows_the_file(csv_data, tmp_path):
    """An ONNX file exported with flip averaging as its default: eval flips without a flag
    (yaw = roll = 0 on the constant model) and --no-flip-average gives back P0's angles."""
    from asgexport.onnx_export import export_onnx

    root, _ = csv_data
    model = export_onnx(ConstantModel(), tmp_path / "flip.onnx", flip_average=True)
    figures = {}
    for flag in ([], ["--no-flip-average"]):
        r = CliRunner().invoke(app, ["eval", "--data", str(root), "--format", "csv", "--model",
                                     str(model), "--json", str(tmp_path / "e.json"),
                                     "--no-progress", *flag])
        assert r.exit_code == 0, r.output
        figures[bool(flag)] = json.loads((tmp_path / "e.json").read_text())
    assert figures[False]["flip_average"] and not figures[True]["flip_average"]
    rows = csv_data[1]
    assert figures[False]["yaw"] == pytest.approx(np.abs(rows[:, 1]).mean(), abs=1e-3)
    assert figures[True]["yaw"] == pytest.approx(np.abs(rows[:, 1] - P0[1]).mean(), abs=1e-3)


def test_yaw_only_format_reports_yaw(tmp_path, oracle_onnx):
    yaws = [10.0, -40.0, 70.0, 95.0, 120.0]  # 120 is outside the protocol's 99 and dropped
    write_yaw_dataset(tmp_path / "yaw", yaws)
    res = evaluate.run_eval(tmp_path / "yaw", "aflw-yaw", oracle_onnx, progress=False)
    err = np.abs(np.array(yaws[:4]) - P0[1])
    assert res["n"] == 4 and res["yaw"] == pytest.approx(err.mean(), abs=1e-4)
    assert res["yaw_median"] == pytest.approx(np.median(err), abs=1e-4)
    assert res["mae"] is None and res["pitch"] is None and res["roll"] is None
    assert res["bins"]["0-30"] == {"n": 1, "yaw": pytest.approx(10.0, abs=1e-4)}
    assert res["bins"]["30-60"]["yaw"] == pytest.approx(60.0, abs=1e-4)
    assert res["bins"]["60-99"]["n"] == 2
    assert res["bins"]["60-99"]["yaw"] == pytest.approx((50.0 + 75.0) / 2, abs=1e-4)


def test_checkpoint_and_its_onnx_agree_within_0_01_deg(csv_data, tmp_path):
    from asgexport.onnx_export import export_onnx

    from asgpose.models import create_model, save_checkpoint

    root, _ = csv_data
    torch.manual_seed(0)
    model = create_model("asg", backbone="tiny", input_size=32, lattice_size=60)
    # A slightly informative head: predictions spread over the sphere, not all at the origin.
    with torch.no_grad():
        model.head.weight.mul_(20.0)
    ckpt = save_checkpoint(tmp_path / "m.pt", model)
    onnx_path = export_onnx(ckpt, tmp_path / "m.onnx")
    a = evaluate.run_eval(root, "csv", ckpt, progress=False)
    b = evaluate.run_eval(root, "csv", onnx_path, progress=False)
    assert a["model"].startswith("torch:") and b["model"].startswith("onnx:")
    for k in ("mae", "pitch", "yaw", "roll", "maev", "geodesic", "yaw_median"):
        assert abs(a[k] - b[k]) <= 0.01, (k, a[k], b[k])
    for name in a["bins"]:
        if a["bins"][name]["n"]:
            assert abs(a["bins"][name]["mae"] - b["bins"][name]["mae"]) <= 0.01
    assert a["mae"] > 1.0  # a random model is far from the labels: the check is not vacuous


def test_detector_crop_on_faceless_images_misses_all(csv_data, oracle_onnx):
    pytest.importorskip("asgapp.detector")
    root, _ = csv_data
    res = evaluate.run_eval(root, "csv", oracle_onnx, crop="detector", progress=False)
    assert res["crop"] == "detector" and res["n_missed"] == 8 and res["n"] == 0


def test_bad_inputs_exit_nonzero_with_one_line(csv_data, oracle_onnx, tmp_path, monkeypatch):
    root, _ = csv_data
    (tmp_path / "broken.onnx").write_bytes(b"not a model")
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    cases = [
        ["--data", str(tmp_path / "missing"), "--format", "csv", "--model", str(oracle_onnx)],
        ["--data", str(root), "--format", "nosuch", "--model", str(oracle_onnx)],
        ["--data", str(root), "--format", "csv", "--model", str(tmp_path / "broken.onnx")],
        ["--data", str(root), "--format", "csv", "--model", str(tmp_path / "broken.pt")],
        ["--data", str(root), "--format", "csv", "--model", str(tmp_path / "absent.onnx")],
        ["--data", str(root), "--format", "aflw2000", "--model", str(oracle_onnx)],
        ["--data", str(root), "--format", "csv", "--model", str(oracle_onnx), "--crop", "eyes"],
        ["--data", str(root), "--format", "csv"],  # no --model and no shipped default
    ]
    import asgapp.estimator

    monkeypatch.setattr(asgapp.estimator, "default_model_path", lambda: tmp_path / "none.onnx")
    runner = CliRunner()
    for args in cases:
        r = runner.invoke(app, ["eval", *args, "--no-progress"])
        assert r.exit_code == 2 and isinstance(r.exception, SystemExit), (args, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, r.stderr)
    assert "default model" in r.stderr


def test_onnx_evaluation_does_not_load_torch(csv_data, oracle_onnx):
    root, _ = csv_data
    code = ("import sys; from asgpose.evaluate import run_eval; "
            f"r = run_eval({str(root)!r}, 'csv', {str(oracle_onnx)!r}, progress=False); "
            "assert r['n'] == 8; "
            "assert not [m for m in sys.modules if m.split('.')[0] == 'torch'], 'torch loaded'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_real_process_prints_one_line_not_a_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "asgpose.cli", "eval", "--data", str(tmp_path),
                        "--format", "nosuch", "--json", str(tmp_path / "x.json")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and r.stderr.startswith("error: unknown format 'nosuch'")
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.json").exists()


@pytest.mark.shared
def test_aflw2000_fixtures_through_the_cli_with_known_answers(oracle_onnx, tmp_path):
    """Real AFLW2000-3D files (read from ../shared at run time): reader, protocol filter and
    landmark crops feed the figures; the oracle's errors follow from the .mat labels."""
    from asgpose.datasets import read_dataset
    from tests.conftest import shared_path

    root = shared_path("data", "pose-fixtures", "aflw2000-16")
    recs = read_dataset(root, "aflw2000")
    truth = np.stack([r.euler_deg for r in recs])
    res = evaluate.run_eval(root, "aflw2000", oracle_onnx, progress=False)
    assert res["n"] == len(recs) >= 1
    assert res["mae"] == pytest.approx(np.abs(truth - P0).mean(), abs=1e-3)
    assert sum(b["n"] for b in res["bins"].values()) == len(recs)


class ChannelModel(PoseModel):
    """Predicts ``diag(c0, c1, c2)`` from the mean of each input channel: shows exactly which
    colour order and statistics the evaluation fed it."""

    def __init__(self, input_size: int = 32):
        super().__init__()
        self.config = {"name": "channels", "input_size": input_size}

    def forward(self, x):
        m = x.mean(dim=(2, 3))  # (B, 3)
        return {"matrix": m[:, :, None] * torch.eye(3)}


def test_onnx_predictor_uses_the_models_colour_order_and_statistics(tmp_path):
    import onnx
    from asgexport.onnx_export import export_onnx

    path = export_onnx(ChannelModel(), tmp_path / "ch.onnx")
    proto = onnx.load(str(path))
    meta = {p.key: p for p in proto.metadata_props}
    meta["asgpose.color_order"].value = "bgr"
    meta["asgpose.mean"].value = "0.1,0.2,0.3"
    meta["asgpose.std"].value = "0.5,0.5,0.5"
    onnx.save(proto, str(tmp_path / "bgr.onnx"))
    crop = np.zeros((1, 32, 32, 3), np.uint8)
    crop[..., 0], crop[..., 1], crop[..., 2] = 255, 51, 0  # B, G, R
    for name, want in (("ch.onnx", ((0 - .485) / .229, (.2 - .456) / .224, (1 - .406) / .225)),
                       ("bgr.onnx", ((1 - .1) / .5, (.2 - .2) / .5, (0 - .3) / .5))):
        pred = evaluate.OnnxPredictor(tmp_path / name)
        got = np.diag(pred.predict(pred.to_input(crop))[0])
        np.testing.assert_allclose(got, want, atol=1e-5, err_msg=name)
    meta["asgpose.color_order"].value = "yuv"
    onnx.save(proto, str(tmp_path / "bad.onnx"))
    with pytest.raises(evaluate.EvalError, match="bad asgpose metadata"):
        evaluate.OnnxPredictor(tmp_path / "bad.onnx")


def test_eval_without_model_uses_the_shipped_model(csv_data):
    from asgapp.estimator import default_model_path

    root, _ = csv_data
    shipped = default_model_path()
    if not shipped.is_file():
        pytest.fail(f"no shipped model at {shipped}")
    by_default = evaluate.run_eval(root, "csv", None, progress=False)
    explicit = evaluate.run_eval(root, "csv", shipped, progress=False)
    assert by_default["n"] == 8 and by_default["mae"] == explicit["mae"]
    meta = evaluate.OnnxPredictor(shipped).session.get_modelmeta().custom_metadata_map
    assert meta["asgpose.data_license"] == "CC0-1.0"
    for key in ("asgpose.input_size", "asgpose.color_order", "asgpose.mean", "asgpose.std",
                "asgpose.lattice_size", "asgpose.version", "asgpose.model_version"):
        assert meta.get(key), key


def test_peer_file_gives_pitch_and_roll_offsets_against_the_peer(tmp_path):
    """aflw-yaw-val's peer file becomes records' peer_deg (empty rows: none); summarize reports
    prediction minus peer (median, MAE, per |yaw| bin), wrapping angles."""
    from asgpose.datasets import read_dataset

    write_yaw_dataset(tmp_path, [10.0, -40.0, 70.0, 5.0])
    (tmp_path / "peer_mediapipe_pose.csv").write_text(
        "name,mp_pitch,mp_yaw,mp_roll\nimage00000.jpg,1.0,9.0,-2.0\n"
        "image00001.jpg,-3.0,-38.0,179.0\nimage00002.jpg,,,\nimage00003.jpg,0,4,0\n")
    recs = read_dataset(tmp_path, "aflw-yaw")
    assert recs[2].peer_deg is None and np.allclose(recs[1].peer_deg, [-3.0, -38.0, 179.0])
    pred = np.array([[5.0, 10.0, 0.0], [-1.0, -40.0, -179.0], [0, 70, 0], [4.0, 5.0, 1.0]])
    M = geometry.euler_deg_to_matrix(pred)
    result, _ = evaluate.summarize(recs, M, np.ones(4, bool))
    peer = result["peer"]
    assert peer["n"] == 3
    assert peer["pitch_median"] == pytest.approx(4.0)  # +4, +2, +4
    assert peer["pitch_mae"] == pytest.approx(10.0 / 3)
    assert peer["roll_median"] == pytest.approx(2.0)  # +2, +2 (not -358), +1
    assert peer["bins"]["30-60"]["n"] == 1 and peer["bins"]["60-99"] == {"n": 0}
    # The line through (1, 5), (-3, -1), (0, 4): slope 120/78, through the means (-2/3, 8/3).
    assert peer["pitch_slope"] == pytest.approx(120 / 78)
    assert peer["pitch_at_zero"] == pytest.approx(8 / 3 + 120 / 78 * 2 / 3)
    (tmp_path / "peer_mediapipe_pose.csv").unlink()
    result, _ = evaluate.summarize(read_dataset(tmp_path, "aflw-yaw"), M, np.ones(4, bool))
    assert "peer" not in result


def test_pitch_line_separates_a_scale_error_from_an_offset():
    """A model that reads pitch at half scale but unbiased at 0 has a positive median error on
    a set whose median pitch is negative: the line gives back slope 0.5 and 0 at zero. Peer
    pitches past the range are left out, and too few faces give NaN."""
    peer = np.linspace(-25.0, 15.0, 81)  # median -5
    pred = 0.5 * peer
    assert np.median(pred - peer) == pytest.approx(2.5)
    line = evaluate.pitch_line(pred, peer)
    assert line["pitch_slope"] == pytest.approx(0.5) and line["pitch_at_zero"] == pytest.approx(0)
    wild = evaluate.pitch_line(np.r_[pred + 2.0, 500.0], np.r_[peer, 60.0])
    assert wild["pitch_slope"] == pytest.approx(0.5) and wild["pitch_at_zero"] == pytest.approx(2)
    assert np.isnan(evaluate.pitch_line(np.ones(2), np.arange(2.0))["pitch_slope"])
    assert np.isnan(evaluate.pitch_line(np.ones(5), np.zeros(5))["pitch_at_zero"])
