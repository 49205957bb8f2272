"""ONNX export: contract (names, shapes, metadata), parity with torch in onnxruntime and in
Debian's OpenCV 4.6 DNN (skipped when ``/usr/bin/python3`` has no cv2), int8, bad input."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from _asgdata import write_csv_dataset
from asgexport import parity
from asgexport.onnx_export import (
    AsgExportHead,
    export_onnx,
    inline_identity_initializers,
    read_metadata,
)
from typer.testing import CliRunner

from asgpose import preprocess
from asgpose.cli import app
from asgpose.models import create_model, save_checkpoint

torch.set_num_threads(1)


def _model(backbone: str = "tiny", size: int = 32, m: int = 60, seed: int = 0):
    torch.manual_seed(seed)
    model = create_model("asg", backbone=backbone, input_size=size, lattice_size=m).eval()
    with torch.no_grad():
        model.head.weight.mul_(20.0)  # peaked distributions: differences show up
    return model


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    model = _model()
    path = export_onnx(model, tmp_path_factory.mktemp("exp") / "tiny.onnx", with_probs=True,
                       data_license="CC0-1.0 (synthetic)")
    return model, path


def test_contract_names_shapes_and_metadata(tiny):
    model, path = tiny
    proto = onnx.load(str(path))
    assert proto.opset_import[0].version == 17
    assert [i.name for i in proto.graph.input] == ["input"]
    assert [o.name for o in proto.graph.output] == ["matrix", "asg", "probs"]
    for v in (*proto.graph.input, *proto.graph.output):
        assert v.type.tensor_type.shape.dim[0].dim_param  # dynamic batch
    meta = read_metadata(path)
    for k, v in preprocess.metadata(32).items():
        assert meta[k] == v
    assert meta["asgpose.lattice_size"] == "60"
    assert meta["asgpose.model_name"] == "asg-tiny"
    assert meta["asgpose.data_license"] == "CC0-1.0 (synthetic)"
    assert meta["asgpose.version"] and "matrix" in meta["asgpose.outputs"]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    shapes = [o.shape for o in sess.run(None, {"input": np.zeros((3, 3, 32, 32), np.float32)})]
    assert shapes == [(3, 3, 3), (3, 3, 2), (3, 3, 60)]


def test_onnxruntime_matches_torch_within_1e_4(tiny):
    model, path = tiny
    res = parity.check_onnxruntime(model, path, batches=(1, 2, 5))
    assert res["ok"] and set(res["max_abs"]) == {"matrix", "asg", "probs"}
    assert max(res["max_abs"].values()) <= 1e-4


def test_export_head_equals_model_forward():
    model = _model()
    x = torch.randn(3, 3, 32, 32)
    with torch.no_grad():
        ref, got = model(x), AsgExportHead(model, with_probs=True)(x)
    for name, t in zip(("matrix", "asg", "probs"), got, strict=True):
        assert torch.allclose(t, ref[name], atol=1e-6), name


def test_identity_initializers_are_inlined():
    # Zero-initialised biases are equal constants: the exporter shares them through Identity.
    x = torch.randn(1, 4)
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.Linear(4, 4))
    for lin in net:
        torch.nn.init.zeros_(lin.bias)
    import io
    import warnings

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (x,), buf, dynamo=False, opset_version=17)
    proto = onnx.load_from_string(buf.getvalue())
    n_identity = sum(n.op_type == "Identity" for n in proto.graph.node)
    removed = inline_identity_initializers(proto)
    assert removed == n_identity >= 1
    assert not any(n.op_type == "Identity" for n in proto.graph.node)
    onnx.checker.check_model(proto)
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        assert np.allclose(sess.run(None, {sess.get_inputs()[0].name: x.numpy()})[0],
                           net(x).numpy(), atol=1e-6)


def _need_system_cv2() -> str:
    v = parity.system_cv2_version()
    if v is None:
        pytest.skip(f"{parity.SYSTEM_PYTHON} has no cv2 (Debian python3-opencv)")
    return v


@pytest.mark.parametrize("backbone,size", [("tiny", 32),
                                           pytest.param("resnet18", 64, marks=pytest.mark.slow)])
def test_debian_opencv_dnn_loads_and_matches_at_batch_1_and_2(backbone, size, tmp_path):
    version = _need_system_cv2()
    model = _model(backbone, size, m=600)
    path = export_onnx(model, tmp_path / "m.onnx", with_probs=True)
    res = parity.check_opencv(model, path, batches=(1, 2))
    assert "error" not in res, res
    assert res["cv2"] == version and res["ok"], res
    assert max(res["max_abs"].values()) <= 1e-4


def test_cli_export_check_int8_and_bad_input(tmp_path):
    model = _model()
    ckpt = save_checkpoint(tmp_path / "m.pt", model)
    write_csv_dataset(tmp_path / "calib", n=8, size=32)
    runner = CliRunner()
    r = runner.invoke(app, ["export", str(ckpt), "--out", str(tmp_path / "m.onnx"), "--check",
                            "--int8", "--calib", str(tmp_path / "calib")])
    assert r.exit_code == 0, r.output
    assert "onnxruntime vs torch" in r.stdout and " ok" in r.stdout
    q = tmp_path / "m.int8.onnx"
    qp = onnx.load(str(q))
    assert any(n.op_type == "QuantizeLinear" for n in qp.graph.node)
    meta = read_metadata(q)
    assert meta["asgpose.input_size"] == "32" and "int8" in meta["asgpose.quantization"]
    x = parity.sample_inputs(32, (2,))[0]
    assert np.isfinite(parity.ort_outputs(q, x)["matrix"]).all()

    (tmp_path / "bad.pt").write_bytes(b"junk")
    for args in ([str(tmp_path / "absent.pt")], [str(tmp_path / "bad.pt")],
                 [str(ckpt), "--int8"], [str(ckpt), "--int8", "--calib", str(tmp_path / "no")]):
        r = runner.invoke(app, ["export", *args, "--out", str(tmp_path / "x.onnx")])
        assert r.exit_code == 2, (args, r.output)
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: ")
    assert not (tmp_path / "x.onnx").exists()


def test_regression_model_exports_matrix_only(tmp_path):
    torch.manual_seed(0)
    model = create_model("quaternion", backbone="tiny", input_size=32).eval()
    path = export_onnx(model, tmp_path / "q.onnx")
    assert [o.name for o in onnx.load(str(path)).graph.output] == ["matrix"]
    assert parity.check_onnxruntime(model, path)["ok"]


def test_decode_temperature_and_flip_default_are_exported(tmp_path):
    """``temperature`` T: the file decodes softmax(logits / T) (checked against the model's
    logits in numpy, and by the parity checks, which read T from the file); T and the flip
    default are in the metadata; T < 1 lengthens the expected vectors (toward the mode)."""
    from asgexport.onnx_export import ExportError

    model = _model()
    path = export_onnx(model, tmp_path / "t.onnx", with_probs=True, temperature=0.5,
                       flip_average=True)
    assert not model.training  # export leaves the caller's model in eval mode
    meta = read_metadata(path)
    assert meta["asgpose.decode_temperature"] == "0.5" and meta["asgpose.flip_average"] == "1"
    assert parity.file_temperature(path) == 0.5
    x = parity.sample_inputs(32, (3,))[0]
    got = parity.ort_outputs(path, x)
    with torch.no_grad():
        logits = model(torch.from_numpy(x))["logits"].double().numpy()
    z = logits / 0.5
    p = np.exp(z - z.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    np.testing.assert_allclose(got["probs"], p, atol=1e-5)
    want = np.einsum("bkm,md->bdk", p, model.lattice.double().numpy())
    np.testing.assert_allclose(got["matrix"], want, atol=1e-5)
    assert parity.check_onnxruntime(model, path)["ok"]
    if parity.system_cv2_version() is not None:
        assert parity.check_opencv(model, path)["ok"]

    plain = export_onnx(model, tmp_path / "p.onnx")
    meta = read_metadata(plain)
    assert meta["asgpose.decode_temperature"] == "1" and meta["asgpose.flip_average"] == "0"
    base = parity.ort_outputs(plain, x)["matrix"]
    assert np.linalg.norm(got["matrix"], axis=1).mean() > np.linalg.norm(base, axis=1).mean()
    with pytest.raises(ExportError, match="temperature"):
        export_onnx(model, tmp_path / "z.onnx", temperature=0.0)
    q = create_model("quaternion", backbone="tiny", input_size=32).eval()
    with pytest.raises(ExportError, match="temperature"):
        export_onnx(q, tmp_path / "q.onnx", temperature=0.5)


def _trained_like(backbone: str, seed: int = 1):
    """A model with non-trivial BatchNorm statistics and scales, as after training."""
    model = _model(backbone, 32)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.copy_(torch.randn(mod.num_features, generator=g) * 0.2)
                mod.running_var.copy_(torch.rand(mod.num_features, generator=g) + 0.5)
                mod.weight.copy_(torch.rand(mod.num_features, generator=g) + 0.5)
                mod.bias.copy_(torch.randn(mod.num_features, generator=g) * 0.1)
    return model


@pytest.mark.parametrize("backbone", ["resnet18_half", "resnet18"])
def test_weights_read_back_from_onnx_compute_what_the_file_computes(backbone, tmp_path):
    """BatchNorm is folded into the convolutions by the exporter; read back, the model in eval
    mode matches the original (with non-trivial BatchNorm statistics) and the file."""
    from asgpose.models.onnx_weights import model_from_onnx

    model = _trained_like(backbone)
    g = torch.Generator().manual_seed(1)
    path = export_onnx(model, tmp_path / "m.onnx", data_license="CC0-1.0")
    back = model_from_onnx(path)
    assert back.config["backbone"] == backbone
    x = torch.randn(2, 3, 32, 32, generator=g)
    with torch.no_grad():
        a, b = model(x), back(x)
    assert torch.allclose(a["logits"], b["logits"], atol=1e-4)
    # The matrix is decoded from those logits, so it gets their tolerance: folded BatchNorm
    # rounds otherwise, and on the AVX2 EPYC of session 18 the full-width ResNet-18's matrices
    # differed by just over 1e-5.
    assert torch.allclose(a["matrix"], b["matrix"], atol=1e-4)


def test_warm_start_from_onnx_and_a_mismatch_is_a_config_error(tmp_path):
    from asgpose import config as cfgs
    from asgpose import train as tr
    from asgpose.models.onnx_weights import model_from_onnx

    path = export_onnx(_model("resnet18_half", 32), tmp_path / "m.onnx", data_license="CC0-1.0")
    write_csv_dataset(tmp_path / "d", n=8, size=32)
    cfg = cfgs.apply_overrides(cfgs.DEFAULTS, [
        f"data.train=[{{format: csv, root: {tmp_path / 'd'}}}]", "model.backbone=resnet18_half",
        "model.input_size=32", "model.lattice_size=60", "batch_size=4", "epochs=1",
        "amp=false", f"init_from={path}", "data.num_workers=0"])
    state = tr.train(cfg, tmp_path / "run", progress=False, stop_at_step=1)
    assert state["global_step"] == 1
    want = model_from_onnx(path).state_dict()
    m = create_model("asg", backbone="resnet18_half", input_size=32, lattice_size=60)
    tr.warm_start(m, path)
    assert all(torch.equal(m.state_dict()[k], want[k]) for k in want)
    bad = cfgs.apply_overrides(cfg, ["model.backbone=resnet18"])
    with pytest.raises(cfgs.ConfigError, match="train.init_from: .*does not match"):
        tr.train(bad, tmp_path / "run2", progress=False, stop_at_step=1)


def test_calibrated_batchnorms_keep_the_files_function_in_train_mode_too(tmp_path):
    """As read back, eval mode computes the file and train mode (batch statistics) does not;
    calibrated on a batch, eval mode still computes the file and train mode on a batch like
    it computes the file too."""
    from asgpose.models.onnx_weights import calibrate_batchnorm, model_from_onnx

    path = export_onnx(_trained_like("resnet18_half"), tmp_path / "m.onnx")
    g = torch.Generator().manual_seed(2)
    x_cal = torch.randn(64, 3, 32, 32, generator=g)
    x = x_cal[:16]
    back = model_from_onnx(path)
    with torch.no_grad():
        want = back.eval()(x)["matrix"]
        raw_train = back.train()(x)["matrix"]
    assert (raw_train - want).abs().max() > 0.05  # renormalised: another function
    back = model_from_onnx(path)
    n = calibrate_batchnorm(back, x_cal)
    assert n == sum(isinstance(m, torch.nn.BatchNorm2d) for m in back.modules()) > 10
    with torch.no_grad():
        assert torch.allclose(back.eval()(x)["matrix"], want, atol=1e-4)
        assert (back.train()(x_cal)["matrix"][:16] - want).abs().max() < 1e-3
    # Not folded identities any more: a second calibration changes nothing.
    before = {k: v.clone() for k, v in back.state_dict().items()}
    assert calibrate_batchnorm(back, x_cal) == 0
    assert all(torch.equal(before[k], v) for k, v in back.state_dict().items())


def test_warm_start_with_calibration_starts_the_run_on_the_files_function(tmp_path):
    from asgpose import config as cfgs
    from asgpose import train as tr

    path = export_onnx(_trained_like("resnet18_half"), tmp_path / "m.onnx")
    write_csv_dataset(tmp_path / "d", n=8, size=32)
    cfg = cfgs.apply_overrides(cfgs.DEFAULTS, [
        f"data.train=[{{format: csv, root: {tmp_path / 'd'}}}]", "model.backbone=resnet18_half",
        "model.input_size=32", "model.lattice_size=60", "batch_size=4", "epochs=1",
        "amp=false", f"init_from={path}", "data.num_workers=0", "lr=0.000000000001",
        "warmup_steps=0", "ema_decay=0"])
    scales = {}
    for on in (False, True):
        run = tmp_path / f"run_{on}"
        tr.train(cfgs.apply_overrides(cfg, [f"init_bn_calibration={str(on).lower()}"]), run,
                 progress=False)  # 2 steps at lr ~0: the BatchNorm scales stay as they started
        sd = torch.load(run / "last.pt", weights_only=True)["state_dict"]
        scales[on] = torch.cat([v for k, v in sd.items() if k.endswith("bn1.weight")])
    assert torch.allclose(scales[False], torch.ones_like(scales[False]), atol=1e-6)
    assert (scales[True] - 1).abs().max() > 0.05  # sqrt(v + eps) of the images' statistics
    with pytest.raises(cfgs.ConfigError, match="init_bn_calibration must be true or false"):
        cfgs.parse(cfgs.apply_overrides(cfg, ["init_bn_calibration=3"]))
