"""Model factory, ASG-LDL heads and loss, regression ablations, checkpoints, ONNX friendliness."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from asgpose import geometry
from asgpose.models import (
    MODEL_NAMES,
    create_model,
    load_checkpoint,
    save_checkpoint,
)
from asgpose.models import rotations as rot

torch.set_num_threads(1)

M = 600
ASG_VARIANTS = [("asg", {}), ("asg", {"target": "official"}), ("asg", {"adaptive": False}),
                ("asg", {"target": "sg"}), ("sg", {}), ("asg_fixed", {"lam": 30.0, "eta": 8.0})]
REGRESSION = ["euler", "quaternion", "lie", "matrix"]


def _rotations(n: int, seed: int = 0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    return torch.as_tensor(geometry.random_rotations(n, np.random.default_rng(seed)), dtype=dtype)


def _asg_rows(k: int) -> list[int]:
    """Rows of the fused head that produce head k's two ASG scalars."""
    s = k * (M + 2) + M
    return [s, s + 1]


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("backbone", ["tiny", "resnet18"])
def test_every_model_builds_and_runs(name, backbone):
    torch.manual_seed(0)
    model = create_model(name, backbone=backbone)
    out = model(torch.randn(2, 3, 64, 64))
    assert out["matrix"].shape == (2, 3, 3)
    parts = model.loss(out, _rotations(2))
    assert "total" in parts and torch.isfinite(parts["total"])
    parts["total"].backward()
    if name in REGRESSION:
        R = out["matrix"].detach().double()
        eye = torch.eye(3, dtype=R.dtype).expand(2, 3, 3)
        torch.testing.assert_close(R.transpose(1, 2) @ R, eye, atol=1e-5, rtol=0)
        torch.testing.assert_close(torch.linalg.det(R), torch.ones(2, dtype=R.dtype), atol=1e-5,
                                   rtol=0)
    else:
        assert out["asg"].shape == (2, 3, 2)
        assert out["logits"].shape == (2, 3, M) and out["probs"].shape == (2, 3, M)
        assert set(parts) >= {"total", "kl", "mse"}


@pytest.mark.parametrize("backbone", ["resnet50", "resnet18_half", "mobilenetv3",
                                      "mobilenetv3_small"])
def test_other_backbones(backbone):
    model = create_model("asg", backbone=backbone).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, 64, 64))
    assert out["matrix"].shape == (2, 3, 3) and out["asg"].shape == (2, 3, 2)


@pytest.mark.parametrize("name,cfg", ASG_VARIANTS)
def test_asg_matrix_columns_are_the_expected_vectors(name, cfg):
    model = create_model(name, backbone="tiny", **cfg).eval()
    with torch.no_grad():
        out = model(torch.randn(3, 3, 32, 32))
    lattice = torch.as_tensor(__import__("asgpose.lattice").lattice.fibonacci_lattice(M),
                              dtype=torch.float32)
    probs = torch.softmax(out["logits"], -1)
    torch.testing.assert_close(out["probs"], probs)
    for k in range(3):
        torch.testing.assert_close(out["matrix"][:, :, k], probs[:, k] @ lattice)


def test_asg_parameters_are_positive_and_floored():
    model = create_model("asg", backbone="tiny", lambda_min=2.0)
    with torch.no_grad():
        for k in range(3):
            model.head.bias[_asg_rows(k)] = -1e4
    out = model(torch.randn(2, 3, 32, 32))
    torch.testing.assert_close(out["asg"], torch.full((2, 3, 2), 2.0))


def test_asg_parameters_start_at_the_configured_values():
    model = create_model("asg", backbone="tiny", lam=25.0, eta=4.0)
    with torch.no_grad():
        model.head.weight.zero_()
        out = model(torch.randn(2, 3, 32, 32))
    torch.testing.assert_close(out["asg"][..., 0], torch.full((2, 3), 25.0))
    torch.testing.assert_close(out["asg"][..., 1], torch.full((2, 3), 4.0))


def test_official_variant_leaves_lambda_eta_unconstrained():
    model = create_model("asg", backbone="tiny", target="official")
    with torch.no_grad():
        model.head.weight.zero_()
        for k in range(3):
            model.head.bias[_asg_rows(k)] = -5.0
    out = model(torch.randn(2, 3, 32, 32))
    torch.testing.assert_close(out["asg"], torch.full((2, 3, 2), -5.0))  # a ring target
    assert set(model.loss(out, _rotations(2))) == {"total", "kl", "mse"}


def test_config_recreates_the_model():
    for name, cfg in ASG_VARIANTS + [(n, {}) for n in REGRESSION]:
        model = create_model(name, backbone="tiny", **cfg)
        assert create_model(**model.config).config == model.config


def test_fixed_variant_reports_its_constants():
    model = create_model("asg_fixed", backbone="tiny", lam=30.0, eta=8.0)
    out = model(torch.randn(2, 3, 32, 32))
    torch.testing.assert_close(out["asg"], torch.tensor([30.0, 8.0]).expand(2, 3, 2))


@pytest.mark.parametrize("cfg,reaches", [({}, True), ({"target": "official"}, True),
                                         ({"target": "sg"}, True), ({"adaptive": False}, False)])
def test_kl_gradient_reaches_lambda_eta(cfg, reaches):
    torch.manual_seed(0)
    model = create_model("asg", backbone="tiny", prior_weight=0.0, **cfg)
    parts = model.loss(model(torch.randn(4, 3, 32, 32)), _rotations(4))
    parts["kl"].backward()
    for k in range(3):
        rows = _asg_rows(k)[:1] if cfg.get("target") == "sg" else _asg_rows(k)
        g_w = model.head.weight.grad[rows].abs().sum(1)
        g_b = model.head.bias.grad[rows].abs()
        if reaches:
            assert (g_w > 0).all() and (g_b > 0).all(), (k, g_w, g_b)
        else:
            assert (g_w == 0).all() and (g_b == 0).all()


def test_asg_loss_parts():
    torch.manual_seed(0)
    model = create_model("asg", backbone="tiny", alpha=0.5, prior_weight=0.1)
    R = _rotations(2)
    out = model(torch.randn(2, 3, 32, 32))
    parts = model.loss(out, R)
    expect = parts["kl"] + 0.5 * parts["mse"] + 0.1 * parts["prior"]
    torch.testing.assert_close(parts["total"], expect)
    torch.testing.assert_close(parts["mse"], ((out["matrix"] - R) ** 2).mean())
    assert parts["kl"] > 0
    assert "prior" not in create_model("asg", backbone="tiny", prior_weight=0.0).loss(out, R)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="unknown model"):
        create_model("nope")
    with pytest.raises(ValueError, match="no config key"):
        create_model("asg", backbone="tiny", colour="red")
    with pytest.raises(ValueError, match="unknown backbone"):
        create_model("euler", backbone="vgg")
    with pytest.raises(ValueError, match="unknown target"):
        create_model("asg", backbone="tiny", target="gauss")
    with pytest.raises(ValueError, match="must exceed lambda_min"):
        create_model("asg", backbone="tiny", lam=0.5)


# --- rotation helpers of the regression models --------------------------------------------

def test_euler_to_matrix_matches_geometry():
    a = np.random.default_rng(0).uniform(-1.5, 1.5, size=(20, 3))
    R = rot.euler_to_matrix(torch.as_tensor(a)).numpy()
    np.testing.assert_allclose(R, geometry.euler_to_matrix(a), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_euler(torch.as_tensor(R)).numpy(), a, atol=1e-10)


def test_quaternion_round_trip_matches_geometry():
    R = _rotations(50, dtype=torch.float64)
    q = rot.matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(geometry.quaternion_to_matrix(q.numpy()), R.numpy(), atol=1e-10)
    np.testing.assert_allclose(rot.quaternion_to_matrix(3.0 * q).numpy(), R.numpy(), atol=1e-10)


def test_axis_angle_round_trip_including_near_pi_and_zero():
    w = torch.tensor([[0.0, 0.0, 0.0], [1e-7, 0, 0], [0.3, -0.2, 0.1],
                      [0.0, 0.0, np.pi - 1e-4], [1.0, 2.0, 2.0]], dtype=torch.float64)
    R = rot.axis_angle_to_matrix(w)
    np.testing.assert_allclose((R.transpose(1, 2) @ R).numpy(), np.eye(3)[None].repeat(5, 0),
                               atol=1e-10)
    angle = w.norm(dim=1)
    np.testing.assert_allclose(geometry.geodesic_deg(R.numpy(), np.eye(3)),
                               np.rad2deg(angle.numpy()), atol=1e-5)
    w2 = rot.matrix_to_axis_angle(R)
    np.testing.assert_allclose(rot.axis_angle_to_matrix(w2).numpy(), R.numpy(), atol=1e-7)


def test_special_procrustes_equals_geometry_nearest_rotation():
    A = torch.randn(10, 3, 3, dtype=torch.float64)
    np.testing.assert_allclose(rot.special_procrustes(A).numpy(),
                               geometry.nearest_rotation(A.numpy()), atol=1e-10)


# --- training behaviour -------------------------------------------------------------------

@pytest.mark.slow
def test_tiny_asg_model_overfits_a_few_dozen_samples():
    """Fixed random images mapped to random rotations: memorised to < 2 deg (measured 0.2)."""
    torch.manual_seed(0)
    n = 32
    x = torch.randn(n, 3, 32, 32)
    R = _rotations(n, seed=3)
    model = create_model("asg", backbone="tiny", input_size=32)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(150):
        parts = model.loss(model(x), R)
        opt.zero_grad()
        parts["total"].backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(x)
    err = geometry.geodesic_deg(geometry.nearest_rotation(out["matrix"].double().numpy()),
                                R.double().numpy())
    print(f"overfit: mean geodesic {err.mean():.3f} deg, max {err.max():.3f} deg, "
          f"mean lam, eta {out['asg'].mean((0, 1)).tolist()}")
    assert err.mean() < 2.0
    assert (out["asg"] >= 1.0).all()


# --- checkpoints --------------------------------------------------------------------------

def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("asg", backbone="tiny", target="sg", lam=12.0).eval()
    x = torch.randn(2, 3, 32, 32)
    path = save_checkpoint(tmp_path / "sub" / "ckpt.pt", model, epoch=3, metrics={"mae": 4.5})
    assert sorted(p.name for p in path.parent.iterdir()) == ["ckpt.pt"]  # no temp file left
    loaded, ckpt = load_checkpoint(path)
    assert not loaded.training
    assert loaded.config == model.config
    assert ckpt["epoch"] == 3 and ckpt["metrics"]["mae"] == 4.5
    with torch.no_grad():
        torch.testing.assert_close(loaded(x)["matrix"], model(x)["matrix"])


def test_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="not an asgpose checkpoint"):
        load_checkpoint(other)


def test_pretrained_backbone_from_a_user_state_dict(tmp_path):
    from torchvision.models import mobilenet_v3_small

    torch.manual_seed(1)
    ref = mobilenet_v3_small(weights=None)
    path = tmp_path / "mnv3.pth"
    torch.save(ref.state_dict(), path)
    model = create_model("euler", backbone="mobilenetv3_small", pretrained=str(path))
    torch.testing.assert_close(model.backbone.features[0][0].weight, ref.features[0][0].weight)
    assert model.config["pretrained"] == str(path)
    with pytest.raises(FileNotFoundError):
        create_model("euler", backbone="mobilenetv3_small", pretrained=str(tmp_path / "no.pth"))
    with pytest.raises(ValueError, match="not a state dict for this"):
        create_model("euler", backbone="resnet18", pretrained=str(path))


# --- ONNX ---------------------------------------------------------------------------------

class _Outputs(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, x):
        out = self.model(x)
        return (out["matrix"], out["asg"]) if "asg" in out else (out["matrix"],)


def _randomise_norms(model: torch.nn.Module) -> None:
    """Fresh BN layers fold to identical constants, which the exporter dedupes into Identity
    nodes; trained weights do not, so give the test model distinct statistics."""
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.normal_(0, 0.1, generator=g)
                mod.running_var.uniform_(0.5, 1.5, generator=g)
                mod.weight.uniform_(0.5, 1.5, generator=g)
                mod.bias.normal_(0, 0.1, generator=g)
            elif isinstance(mod, torch.nn.Conv2d) and mod.bias is not None:
                mod.bias.normal_(0, 0.1, generator=g)


def _export(model, path: Path, size: int) -> list[str]:
    import onnx

    names = ["matrix", "asg"] if "asg" in model(torch.zeros(1, 3, size, size)) else ["matrix"]
    # eval() on the wrapper: the exporter restores its training flag on every submodule.
    torch.onnx.export(_Outputs(model).eval(), (torch.randn(2, 3, size, size),), str(path),
                      dynamo=False, opset_version=17, input_names=["input"], output_names=names,
                      dynamic_axes={"input": {0: "B"}, **{n: {0: "B"} for n in names}})
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    # What Debian's OpenCV 4.6 DNN rejects or gets wrong at batch > 1.
    assert not ops & {"Clip", "ReduceL2", "ReduceSum", "Reshape", "Transpose", "Div", "Identity"}
    return names


_CV_CHECK = """
import sys, numpy as np, cv2
net = cv2.dnn.readNetFromONNX(sys.argv[1])
names = sys.argv[3].split(',')
for b in (1, 2):
    x = np.load(sys.argv[2])[:b]
    net.setInput(x)
    outs = net.forward(names)
    for n, o in zip(names, outs):
        ref = np.load(sys.argv[2].replace('x.npy', n + str(b) + '.npy'))
        d = float(np.abs(o.reshape(ref.shape) - ref).max())
        assert d < 1e-4, (n, b, d)
print(cv2.__version__)
"""


@pytest.mark.slow
@pytest.mark.parametrize("name,backbone", [("asg", "tiny"), ("asg_fixed", "tiny"),
                                           ("sg", "tiny"), ("euler", "tiny"),
                                           ("quaternion", "tiny"), ("lie", "tiny"),
                                           ("matrix", "tiny"), ("asg", "mobilenetv3_small")])
def test_onnx_export_runs_in_onnxruntime_and_opencv(tmp_path, name, backbone):
    ort = pytest.importorskip("onnxruntime")
    size = 32 if backbone == "tiny" else 64
    model = create_model(name, backbone=backbone, input_size=size).eval()
    _randomise_norms(model)
    path = tmp_path / "m.onnx"
    names = _export(model, path, size)
    sess = ort.InferenceSession(str(path))
    x = np.random.default_rng(0).standard_normal((3, 3, size, size)).astype(np.float32)
    np.save(tmp_path / "x.npy", x)
    for b in (1, 2, 3):
        got = sess.run(None, {"input": x[:b]})
        with torch.no_grad():
            ref = model(torch.from_numpy(x[:b]))
        for n, g in zip(names, got, strict=True):
            np.save(tmp_path / f"{n}{b}.npy", g)
            r = ref[n].numpy()
            if name == "matrix" and n == "matrix":  # exported raw; the runtime projects it
                g = geometry.nearest_rotation(g)
            np.testing.assert_allclose(g, r, atol=1e-4)
    debian = Path("/usr/bin/python3")
    if not debian.exists() or shutil.which(str(debian)) is None:
        pytest.skip("no system python with Debian's OpenCV")
    probe = subprocess.run([str(debian), "-c", "import cv2"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("system python has no cv2")
    res = subprocess.run([str(debian), "-c", _CV_CHECK, str(path), str(tmp_path / "x.npy"),
                          ",".join(names)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    print(f"{name}/{backbone}: OpenCV {res.stdout.strip()} matches onnxruntime at batch 1, 2")


def test_no_torch_in_lattice_module():
    code = "import sys, asgpose.lattice; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_resnet18_half_is_resnet18_at_half_width():
    from asgpose.models.backbones import build_backbone

    half, full = build_backbone("resnet18_half"), build_backbone("resnet18")
    assert half.out_features == 256 and full.out_features == 512
    n_half = sum(p.numel() for p in half.parameters())
    n_full = sum(p.numel() for p in full.parameters())
    # Every conv has half the inputs and half the outputs: about a quarter of the weights.
    assert 0.24 < n_half / n_full < 0.26
    widths = [m.out_channels for m in half.modules() if isinstance(m, torch.nn.Conv2d)]
    assert widths[0] == 32 and max(widths) == 256 and len(widths) == 20  # as ResNet-18


def test_heads_run_in_float32_under_bf16_autocast():
    torch.manual_seed(0)
    model = create_model("asg", backbone="tiny").eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        ref = model(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model(x)
    # The expected vectors come out float32; only the backbone's rounding differs.
    assert out["matrix"].dtype == torch.float32 and out["probs"].dtype == torch.float32
    torch.testing.assert_close(out["probs"].sum(-1), torch.ones(2, 3), atol=1e-6, rtol=0)
    assert (out["matrix"] - ref["matrix"]).abs().max() < 0.05
