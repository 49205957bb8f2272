"""The auxiliary landmark head: face points from the renders to the loss, and out of exports.

Known answers: a point's normalised coordinate under the augmentation's warp is where the
warped image shows it (a bright dot, any zoom, shift or mirror); a mirrored batch swaps the
points' sides; the points take no random draw; the renders' points are the projections that
frame their crops; a packed run with the head learns the points; its export is the file of
the same weights without the head.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _asgdata import tiny_config

from asgpose import config
from asgpose import train as tr
from asgpose.datasets import batch_augment as ba
from asgpose.datasets import packed, read_dataset
from asgpose.datasets.augment import AugmentConfig
from asgpose.face_points import AFLW21_FLIP, AFLW21_NAMES
from asgpose.models import create_model
from asgpose.synth.engine import DatasetSpec, HeadSource, render_sample, write_dataset

torch.set_num_threads(1)

GEOMETRY_ONLY = AugmentConfig(shift=0.15, zoom=(0.7, 1.3), flip=True, jitter_p=0.0, blur_p=0.0,
                              noise_p=0.0)


def test_flip_twins_are_the_mirrored_names():
    assert len(AFLW21_FLIP) == 21 and sorted(AFLW21_FLIP) == list(range(21))
    for i, j in enumerate(AFLW21_FLIP):
        a, b = AFLW21_NAMES[i], AFLW21_NAMES[j]
        assert AFLW21_FLIP[j] == i
        assert a.replace("left", "L").replace("right", "left").replace("L", "right") == b


def test_identity_warp_gives_the_pixel_centres_convention():
    pts = torch.tensor([[[0.0, 0.0], [63.0, 31.5], [-0.5, 64.0 - 0.5]]])
    theta = ba.crop_theta(torch.ones(1), torch.zeros(1), torch.zeros(1),
                          torch.zeros(1, dtype=torch.bool), (64, 64), 64)
    u = ba.points_to_output(pts, theta, (64, 64))
    want = (2 * pts + 1) / 64 - 1
    assert torch.allclose(u, want, atol=1e-6)
    assert torch.allclose(u[0, 2], torch.tensor([-1.0, 1.0]), atol=1e-6)  # outer edges
    assert torch.allclose(ba.normalised_to_pixels(u, 64), pts, atol=1e-5)


def _dot_images(centres: np.ndarray, n: int = 64) -> np.ndarray:
    """``(B, n, n, 3)`` uint8: a Gaussian dot (sigma 1.5 px) at each ``(x, y)``."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    out = []
    for x, y in centres:
        g = np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.5 ** 2))
        out.append(np.repeat((255 * g)[..., None], 3, axis=2))
    return np.clip(np.rint(np.stack(out)), 0, 255).astype(np.uint8)


def _peaks(x: torch.Tensor) -> np.ndarray:
    """``(B, 2)`` intensity-weighted centroid (pixels) of each augmented image's dot."""
    img = x[:, 0].numpy()
    img = img - img.min(axis=(1, 2), keepdims=True)
    img = np.where(img > 0.3 * img.max(axis=(1, 2), keepdims=True), img, 0.0)
    yy, xx = np.mgrid[0:img.shape[1], 0:img.shape[2]]
    w = img.sum(axis=(1, 2))
    return np.stack([(img * xx).sum(axis=(1, 2)) / w, (img * yy).sum(axis=(1, 2)) / w], 1)


@pytest.mark.parametrize("out", [64, 48])
def test_moved_points_land_where_the_warped_image_shows_them(out):
    rng = np.random.default_rng(4)
    centres = rng.uniform(22, 42, size=(16, 2))
    imgs = torch.from_numpy(_dot_images(centres))
    pts = torch.from_numpy(np.c_[centres, np.ones(16)][:, None, :]).float()
    R = torch.eye(3).expand(16, 3, 3).clone()
    x, _, moved = ba.augment_batch(imgs, R, out, GEOMETRY_ONLY,
                                    torch.Generator().manual_seed(1), points=pts,
                                    flip_perm=(0,))
    got = ba.normalised_to_pixels(moved[:, 0, :2], out).numpy()
    assert np.abs(got - _peaks(x)).max() < 0.15
    assert moved[:, 0, 2].eq(1).all()


def test_a_mirrored_image_swaps_the_points_sides_and_points_take_no_draw():
    rng = np.random.default_rng(5)
    centres = rng.uniform(20, 44, size=(32, 2))
    imgs = torch.from_numpy(_dot_images(centres))
    # Point 0 is the dot; point 1 its twin, placed at the image centre.
    pts = torch.from_numpy(np.stack([np.c_[centres, np.ones(32)],
                                     np.tile([31.5, 31.5, 0.0], (32, 1))], 1)).float()
    Rs = torch.from_numpy(np.stack([np.eye(3)] * 32)).float()
    Rs[:, 0, 1] = 0.1  # a term that the mirror F R F negates
    g = torch.Generator().manual_seed(9)
    x, R2, moved = ba.augment_batch(imgs, Rs, 64, GEOMETRY_ONLY, g, points=pts, flip_perm=(1, 0))
    x0, R0 = ba.augment_batch(imgs, Rs, 64, GEOMETRY_ONLY, torch.Generator().manual_seed(9))
    assert torch.equal(x, x0) and torch.equal(R2, R0)
    mirrored = (R2[:, 0, 1] < 0).numpy()
    assert 4 < mirrored.sum() < 28
    dot_row = np.where(mirrored, 1, 0)  # where the dot's coordinates went
    got = ba.normalised_to_pixels(moved[np.arange(32), dot_row, :2], 64).numpy()
    assert np.abs(got - _peaks(x)).max() < 0.15
    vis = moved[np.arange(32), dot_row, 2].numpy()
    assert (vis == 1).all()
    with pytest.raises(ValueError, match="flip_perm"):
        ba.augment_batch(imgs, Rs, 64, GEOMETRY_ONLY, g, points=pts)


def test_render_points_are_the_framing_projections_and_travel_to_the_pack(tmp_path):
    heads = HeadSource(None)
    s = render_sample(3, 0, 48, "train", heads=heads)
    assert s.points.shape == (21, 3) and s.points.dtype == np.float32
    vis = s.points[:, 2] == 1
    assert 8 <= vis.sum() <= 21
    spec = DatasetSpec(n=12, seed=0, size=48, shard_size=8)
    write_dataset(tmp_path / "r", spec, workers=1)
    shard = np.load(tmp_path / "r" / "shard_00000" / "points.npy")
    assert shard.shape == (8, 21, 3)
    np.testing.assert_array_equal(shard[3], s.points)
    recs = read_dataset(tmp_path / "r", "csv")
    assert len(recs) == 12 and all(r.points.shape == (21, 3) for r in recs)
    np.testing.assert_array_equal(recs[3].points, s.points)
    pack = packed.pack_records(recs, tmp_path / "pack")
    np.testing.assert_array_equal(pack.gather_points([3, 0])[0], s.points)
    reopened = packed.open_pack(tmp_path / "pack")
    assert reopened.points is not None and reopened.points.shape == (12, 21, 3)


@pytest.mark.parametrize("angles", [(5.0, 30.0, 0.0), (-10.0, -75.0, 8.0)])
def test_all_points_are_the_marked_points_where_those_are_visible(angles):
    from asgpose import geometry
    from asgpose.synth.camera import perspective_camera
    from asgpose.synth.render import render_head

    inst = HeadSource(None).get(0, 0, "train")
    res = render_head(inst, geometry.euler_deg_to_matrix(angles), perspective_camera(320, 240),
                      size=64)
    vis = np.isfinite(res.face_points_2d).all(axis=1)
    assert vis.any() and np.isfinite(res.face_points_all_2d).all()
    np.testing.assert_allclose(res.face_points_all_2d[vis], res.face_points_2d[vis], atol=1e-3)


def test_points_file_must_match_the_csv_rows(tmp_path):
    spec = DatasetSpec(n=4, seed=0, size=32, shard_size=4)
    write_dataset(tmp_path / "r", spec, workers=1)
    np.save(tmp_path / "r" / "shard_00000" / "points.npy", np.zeros((3, 21, 3), np.float32))
    with pytest.raises(ValueError, match=r"face points of shape \(3, 21, 3\)"):
        read_dataset(tmp_path / "r", "csv")


def test_model_head_outputs_points_and_the_loss_needs_them():
    m = create_model("asg", backbone="tiny", input_size=32, lattice_size=60, landmarks=21,
                     landmark_weight=2.0)
    out = m(torch.randn(2, 3, 32, 32))
    assert out["points"].shape == (2, 21, 2)
    R = torch.eye(3).expand(2, 3, 3)
    tgt = torch.cat([out["points"].detach(), torch.ones(2, 21, 1)], -1)
    parts = m.loss(out, R, tgt)
    assert float(parts["points"].detach()) == pytest.approx(0.0, abs=1e-9)
    far = tgt.clone()
    far[..., :2] += 1.0
    parts_far = m.loss(out, R, far)
    # smooth L1 at |d| = 1 > beta: 1 - beta / 2, weighted by 2 in the total.
    assert float(parts_far["points"].detach()) == pytest.approx(0.99, abs=1e-6)
    gap = float((parts_far["total"] - parts["total"]).detach())
    assert gap == pytest.approx(2 * 0.99, abs=1e-5)
    with pytest.raises(ValueError, match="face points"):
        m.loss(out, R)
    plain = create_model("asg", backbone="tiny", input_size=32, lattice_size=60)
    assert "points" not in plain(torch.randn(1, 3, 32, 32)) and "landmarks" not in plain.config


@pytest.fixture(scope="module")
def point_renders(tmp_path_factory):
    root = tmp_path_factory.mktemp("point_renders")
    write_dataset(root / "train", DatasetSpec(n=24, seed=1, size=40, shard_size=24), workers=1)
    return root


def _landmark_cfg(root, epochs: int) -> dict:
    cfg = tiny_config(root / "train", None, epochs=epochs, batch_size=8, lr=1e-2)
    cfg["data"]["aug"] = None
    cfg["model"].update(landmarks=21, landmark_weight=1.0)
    cfg["data"].update(pipeline="batch", pack_dir=str(root / "pack"))
    return cfg


def test_a_packed_run_with_the_head_learns_the_points(point_renders, tmp_path):
    import json

    state = tr.train(_landmark_cfg(point_renders, 16), tmp_path / "run", progress=False)
    assert state["epoch"] == 16
    recs = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    first, last = recs[0]["loss_points"], recs[-1]["loss_points"]
    # 0.29 -> 0.15 on the AVX-512 EPYC, 0.23 -> 0.14 on session 18's AVX2 one: the point
    # loss falls by a third or more on either, which an untrained head does not do.
    assert last < 0.7 * first


def test_the_head_needs_points_and_the_export_drops_it(point_renders, tmp_path):
    from asgpose.datasets.csvfolder import POINTS_NAME

    cfg = _landmark_cfg(point_renders, 1)
    cfg["data"]["pipeline"] = "sample"
    with pytest.raises(config.ConfigError, match="data.pipeline batch"):
        tr.build_batches(config.parse(cfg))
    bare = tmp_path / "bare"
    write_dataset(bare, DatasetSpec(n=4, seed=2, size=40, shard_size=4), workers=1)
    (bare / "shard_00000" / POINTS_NAME).unlink()
    cfg = _landmark_cfg(point_renders, 1)
    cfg["data"]["train"] = [{"format": "csv", "root": str(bare)}]
    cfg["data"]["pack_dir"] = str(tmp_path / "pack")
    with pytest.raises(config.ConfigError, match="4 of 4 training images have none"):
        tr.build_batches(config.parse(cfg))

    pytest.importorskip("onnxruntime")
    from asgpose.models.onnx_weights import load_onnx_weights, model_config_from_onnx
    from export.onnx_export import export_onnx

    m = create_model("asg", backbone="tiny", input_size=32, lattice_size=60, landmarks=21).eval()
    path = export_onnx(m, tmp_path / "m.onnx")
    cfg_file = model_config_from_onnx(path)
    assert "landmarks" not in cfg_file and "landmark_weight" not in cfg_file
    # Warm start of a model with the head from the file: the pose weights arrive.
    m2 = create_model("asg", backbone="tiny", input_size=32, lattice_size=60, landmarks=21)
    load_onnx_weights(m2, path)
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        assert torch.allclose(m2.eval()(x)["matrix"], m(x)["matrix"], atol=1e-5)


@pytest.mark.parametrize("cell", [(1, 6), (3, 5), (6, 2)])
def test_soft_argmax_reads_a_peaked_map_at_its_cell_centre(cell):
    from asgpose.models.asg_ldl import SoftArgmaxPoints

    head = SoftArgmaxPoints(channels=1, points=1)
    # Make the convolutions pass the map through: the test is of the read-out.
    head.conv = torch.nn.Identity()
    fmap = torch.zeros(1, 1, 8, 8)
    i, j = cell
    fmap[0, 0, i, j] = 60.0
    x, y = head(fmap)[0, 0].tolist()
    # The 2 x upsampling splits the peak over 2 x 2 cells whose centres average to the
    # original cell's, (2 j + 1) / 8 - 1: the same convention as the points' targets. (Not
    # at the border, where the upsampling clamps and a point leans outward.)
    assert x == pytest.approx((2 * j + 1) / 8 - 1, abs=1e-4)
    assert y == pytest.approx((2 * i + 1) / 8 - 1, abs=1e-4)
    flat = head(torch.zeros(1, 1, 8, 8))[0, 0]
    assert torch.allclose(flat, torch.zeros(2), atol=1e-6)  # a flat map: the centre


def test_the_spatial_head_warm_starts_from_a_file_without_it(tmp_path):
    pytest.importorskip("onnxruntime")
    from asgpose.models.onnx_weights import load_onnx_weights, model_config_from_onnx
    from export.onnx_export import export_onnx

    kw = dict(backbone="resnet18_half", input_size=64, lattice_size=60)
    torch.manual_seed(0)
    m = create_model("asg", **kw).eval()
    path = export_onnx(m, tmp_path / "m.onnx")
    m2 = create_model("asg", **kw, landmarks=21, landmark_head="spatial")
    load_onnx_weights(m2, path)  # the head's convolutions are not the file's
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        out = m2.eval()(x)
        assert torch.allclose(out["matrix"], m(x)["matrix"], atol=1e-5)
    assert out["points"].shape == (2, 21, 2) and out["points"].abs().max() < 1
    # Its own export drops the head and says nothing of it.
    cfg_file = model_config_from_onnx(export_onnx(m2.eval(), tmp_path / "m2.onnx"))
    assert not {"landmarks", "landmark_weight", "landmark_head"} & set(cfg_file)
    with pytest.raises(ValueError, match="ResNet backbone"):
        create_model("asg", backbone="tiny", input_size=32, lattice_size=60, landmarks=21,
                     landmark_head="spatial")
    with pytest.raises(ValueError, match="unknown landmark_head"):
        create_model("asg", **kw, landmarks=21, landmark_head="heatmap")
