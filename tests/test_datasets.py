"""Readers, augmentation and the torch Dataset: on tiny files written here, and on the fixtures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.io as sio

from asgpose import crop, geometry, preprocess
from asgpose.datasets import FORMATS, PoseRecord, canonical_format, load_image, read_dataset
from asgpose.datasets.augment import (
    AugmentConfig,
    augment_sample,
    color_jitter,
    flip_pose,
    gaussian_blur,
    gaussian_noise,
    jitter_box,
)
from asgpose.datasets.biwi import BIWI_BOX_MM
from asgpose.datasets.records import image_size
from tests.conftest import shared_path


def _write_image(path, w=64, h=48, ext=".jpg", seed=0, **params):
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.random.default_rng(seed).integers(0, 255, size=(h, w, 3), dtype=np.uint8)
    flags = []
    if params.get("progressive"):
        flags = [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]
    assert cv2.imwrite(str(path.with_suffix(ext)), img, flags)
    return img


def _write_mat(path, angles_deg, pt2d, pt3d=None):
    d = {"Pose_Para": np.array([[*np.deg2rad(angles_deg), 1.0, 2.0, 3.0, 0.001]], np.float32),
         "pt2d": np.asarray(pt2d, np.float64), "roi": np.array([[1, 2, 3, 4]], np.int16)}
    if pt3d is not None:
        d["pt3d_68"] = np.asarray(pt3d, np.float32)
    sio.savemat(str(path), d)


# ---------------------------------------------------------------- records / image size
@pytest.mark.parametrize("ext,progressive", [(".jpg", False), (".jpg", True), (".png", False)])
def test_image_size_from_header(tmp_path, ext, progressive):
    _write_image(tmp_path / "a", w=123, h=45, ext=ext, progressive=progressive)
    assert image_size(tmp_path / f"a{ext}") == (123, 45)


def test_unknown_format_and_missing_roots(tmp_path):
    with pytest.raises(ValueError, match="unknown dataset format"):
        read_dataset(tmp_path, "nope")
    missing = tmp_path / "missing"
    for fmt in FORMATS:
        with pytest.raises((FileNotFoundError, ValueError)) as e:
            read_dataset(missing, fmt)
        assert "\n" not in str(e.value) and str(missing) in str(e.value)
    for fmt in ("300wlp", "aflw2000", "biwi", "csv"):  # existing but empty folder
        with pytest.raises(ValueError) as e:
            read_dataset(tmp_path, fmt)
        assert "\n" not in str(e.value)


# ---------------------------------------------------------------- 3DDFA .mat formats
def _aflw_pt2d():
    x = np.linspace(100, 200, 21)
    y = np.linspace(150, 250, 21)
    x[[0, 5]] = -1  # invisible points: x = -1 (their y is garbage)
    y[[0, 5]] = 999
    return np.stack([x, y])


def test_aflw2000_reader_on_synthetic_files(tmp_path):
    _write_image(tmp_path / "image00001", w=300, h=260)
    _write_mat(tmp_path / "image00001.mat", [10, -20, 5], _aflw_pt2d())
    _write_image(tmp_path / "image00002", w=300, h=260)
    _write_mat(tmp_path / "image00002.mat", [10, -120, 5], _aflw_pt2d())  # protocol drops it
    recs = read_dataset(tmp_path, "aflw2000")
    assert [r.name for r in recs] == ["image00001"]
    r = recs[0]
    np.testing.assert_allclose(r.euler_deg, [10, -20, 5], atol=1e-4)
    assert r.yaw_deg == pytest.approx(-20, abs=1e-4)
    # Visible x: 105..200 (first point dropped), y: 155..250; +0.6 of 95 / 95 each side, clipped.
    vis = _aflw_pt2d()[:, [i for i in range(21) if i not in (0, 5)]]
    x0, y0, x1, y1 = vis[0].min(), vis[1].min(), vis[0].max(), vis[1].max()
    w, h = x1 - x0, y1 - y0
    expect = [max(x0 - 0.6 * w, 0), max(y0 - 0.6 * h, 0),
              min(x1 + 0.6 * w, 300), min(y1 + 0.6 * h, 260)]
    np.testing.assert_allclose(r.box, expect)
    assert len(read_dataset(tmp_path, "aflw2000", max_abs_deg=None)) == 2
    assert r.image.name == "image00001.jpg" and load_image(r).shape == (260, 300, 3)


def test_300wlp_reader_walks_subfolders_and_skips_landmarks(tmp_path):
    pts = np.stack([np.linspace(50, 150, 68), np.linspace(60, 170, 68)])
    for sub, yaw in (("AFW", 30.0), ("AFW_Flip", -30.0), ("HELEN", 105.0)):
        _write_image(tmp_path / sub / f"{sub}_1_0", w=450, h=450)
        _write_mat(tmp_path / sub / f"{sub}_1_0.mat", [1, yaw, 2], pts)
    (tmp_path / "landmarks" / "AFW").mkdir(parents=True)
    sio.savemat(str(tmp_path / "landmarks" / "AFW" / "AFW_1_0_pts.mat"), {"pts_2d": pts.T})
    _write_image(tmp_path / "landmarks" / "AFW" / "AFW_1_0_pts", w=10, h=10)
    (tmp_path / "AFW" / "orphan.mat").write_bytes(b"")  # no image next to it: ignored
    recs = read_dataset(tmp_path, "300wlp")  # no angle filter by default
    assert [r.name for r in recs] == ["AFW/AFW_1_0", "AFW_Flip/AFW_Flip_1_0", "HELEN/HELEN_1_0"]
    assert [round(r.yaw_deg) for r in recs] == [30, -30, 105]
    np.testing.assert_allclose(recs[0].box, crop.landmark_crop_box(pts.T, (450, 450)))
    assert len(read_dataset(tmp_path, "300wlp", max_abs_deg=99)) == 2
    narrower = read_dataset(tmp_path, "300wlp", margin=0.2)[0].box
    assert narrower[2] - narrower[0] < recs[0].box[2] - recs[0].box[0]


def test_mat_without_pose_is_a_clear_error(tmp_path):
    _write_image(tmp_path / "x")
    sio.savemat(str(tmp_path / "x.mat"), {"pt2d": np.zeros((2, 21))})
    with pytest.raises(ValueError, match="no Pose_Para"):
        read_dataset(tmp_path, "aflw2000")


# ---------------------------------------------------------------- BIWI
def _write_biwi(root, R_true, centre, K, T_cal=None):
    d = root / "hpdb" / "07"
    d.mkdir(parents=True)
    Q = geometry.to_camera_orientation(R_true)
    rows = "\n".join(" ".join(f"{v:.9f}" for v in row) + " " for row in Q)
    (d / "frame_00042_pose.txt").write_text(rows + "\n\n" + " ".join(map(str, centre)) + " \n")
    T_cal = np.zeros(3) if T_cal is None else T_cal
    cal = [K, np.zeros((1, 4)), np.eye(3), T_cal[None], np.array([[640, 480]])]
    blocks = ("\n".join(" ".join(map(str, r)) for r in a) for a in cal)
    (d / "rgb.cal").write_text("\n\n".join(blocks))
    _write_image(d / "frame_00042_rgb", w=640, h=480, ext=".png")
    return d


def test_biwi_reader_on_a_synthetic_frame(tmp_path):
    R_true = geometry.euler_deg_to_matrix([12.0, -33.0, 7.0])
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    _write_biwi(tmp_path, R_true, [20.0, -10.0, 1000.0], K, T_cal=np.array([5.0, 0.0, 0.0]))
    (rec,) = read_dataset(tmp_path, "biwi")
    assert rec.name == "07/frame_00042" and rec.image.suffix == ".png"
    assert geometry.geodesic_deg(rec.R, R_true) < 1e-5
    # Centre (20 + 5, -10, 1000) mm -> pixel (332.5, 235); side 500 * 300 / 1000 = 150 px.
    np.testing.assert_allclose(rec.box, [332.5 - 75, 235 - 75, 332.5 + 75, 235 + 75], atol=1e-9)
    assert BIWI_BOX_MM == 300.0
    (wide,) = read_dataset(tmp_path, "biwi", box_mm=600.0)
    assert wide.box[2] - wide.box[0] == pytest.approx(300.0)


def test_biwi_bad_pose_file(tmp_path):
    d = _write_biwi(tmp_path, np.eye(3), [0, 0, 900.0], np.eye(3))
    (d / "frame_00042_pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match="expected 12 numbers"):
        read_dataset(tmp_path, "biwi")


def test_biwi_npz_reader(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, size=(3, 64, 64, 3), dtype=np.uint8)
    pose = np.array([[10.0, -5.0, 2.0], [-40.0, 20.0, -8.0], [120.0, 0.0, 0.0]])  # yaw, pitch, roll
    np.savez(tmp_path / "BIWI_test.npz", image=img, pose=pose)
    recs = read_dataset(tmp_path / "BIWI_test.npz", "biwi-npz")
    assert len(recs) == 2  # |yaw| 120 dropped by the protocol
    np.testing.assert_allclose(recs[1].euler_deg, [20.0, -40.0, -8.0], atol=1e-9)
    assert recs[1].yaw_deg == -40.0 and recs[1].box is None and recs[1].index == 1
    np.testing.assert_array_equal(load_image(recs[1]), img[1])
    np.savez(tmp_path / "bad.npz", x=img)
    with pytest.raises(ValueError, match="'image' and 'pose'"):
        read_dataset(tmp_path / "bad.npz", "biwi-npz")


# ---------------------------------------------------------------- CSV
def test_csv_euler_matrix_box_and_shards(tmp_path):
    a = tmp_path / "shard_000"
    b = tmp_path / "shard_001"
    _write_image(a / "img" / "0", w=40, h=40)
    _write_image(b / "0", w=40, h=40)
    (a / "labels.csv").write_text(
        "image,pitch,yaw,roll,x0,y0,x1,y1,extra\nimg/0.jpg,10,20,-30,1,2,30,35,zzz\n")
    R = geometry.euler_deg_to_matrix([-5.0, 60.0, 15.0])
    (b / "labels.csv").write_text(
        "image," + ",".join(f"r{i}{j}" for i in range(3) for j in range(3)) + "\n"
        "0.jpg," + ",".join(f"{v:.12f}" for v in R.ravel()) + "\n")
    recs = read_dataset(tmp_path, "csv")
    assert [r.name for r in recs] == ["shard_000/img/0.jpg", "shard_001/0.jpg"]
    np.testing.assert_allclose(recs[0].euler_deg, [10, 20, -30], atol=1e-9)
    np.testing.assert_allclose(recs[0].box, [1, 2, 30, 35])
    assert recs[0].image == a / "img" / "0.jpg" and recs[0].image.exists()
    np.testing.assert_allclose(recs[1].R, R, atol=1e-10)
    assert recs[1].box is None and recs[1].yaw_deg == pytest.approx(60.0)
    # A shard folder alone, or its CSV file, reads the same rows.
    assert read_dataset(a, "csv")[0].name == "img/0.jpg"
    assert len(read_dataset(a / "labels.csv", "csv")) == 1


def test_csv_errors_are_one_line(tmp_path):
    (tmp_path / "labels.csv").write_text("image,yaw\na.jpg,3\n")
    with pytest.raises(ValueError, match="pitch,yaw,roll or r00..r22"):
        read_dataset(tmp_path, "csv")
    (tmp_path / "labels.csv").write_text("image,pitch,yaw,roll\na.jpg,1,x,3\n")
    with pytest.raises(ValueError, match=r"labels.csv:2: non-numeric"):
        read_dataset(tmp_path, "csv")


def test_csv_angle_filter_is_optional(tmp_path):
    (tmp_path / "labels.csv").write_text("image,pitch,yaw,roll\na.jpg,0,170,0\nb.jpg,0,10,0\n")
    assert len(read_dataset(tmp_path, "csv")) == 2  # synthetic wide-range data kept
    assert [r.name for r in read_dataset(tmp_path, "csv", max_abs_deg=99)] == ["b.jpg"]


# ---------------------------------------------------------------- aflw-yaw, opal23
def test_aflw_yaw_reader(tmp_path):
    _write_image(tmp_path / "AFLW_GT_crop" / "image1", w=120, h=120)
    (tmp_path / "labels.csv").write_text(
        "name,yaw_deg,lm01_x\nimage1.jpg,-12.5,3\nimage2.jpg,99.5,\n")
    recs = read_dataset(tmp_path, "aflw-yaw")
    assert len(recs) == 1
    r = recs[0]
    assert r.R is None and r.box is None and r.yaw_deg == -12.5 and r.euler_deg is None
    assert r.image == tmp_path / "AFLW_GT_crop" / "image1.jpg"


def test_opal23_reader_negates_yaw(tmp_path):
    (tmp_path / "ann.txt").write_text(
        "#;image;x_min;y_min;w;h;yaw;pitch;roll\nimgs/a.jpg;10;20;30;40;25.0;-10.0;5.0\n")
    (r,) = read_dataset(tmp_path / "ann.txt", "opal23")
    assert r.yaw_deg == -25.0 and r.image == tmp_path / "imgs" / "a.jpg"
    np.testing.assert_allclose(r.euler_deg, [-10.0, -25.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(r.box, [10, 20, 40, 60])
    (tmp_path / "ann.txt").write_text("a.jpg;1;2;3\n")
    with pytest.raises(ValueError, match="expected 8"):
        read_dataset(tmp_path / "ann.txt", "opal23")


# ---------------------------------------------------------------- augmentation
def test_jitter_box_ranges():
    rng = np.random.default_rng(0)
    box = np.array([100.0, 50.0, 200.0, 250.0])
    out = np.array([jitter_box(box, rng, 0.1, (0.8, 1.2)) for _ in range(2000)])
    w, h = out[:, 2] - out[:, 0], out[:, 3] - out[:, 1]
    np.testing.assert_allclose(w / 100.0, h / 200.0)  # one zoom for both axes
    assert 0.8 <= (w / 100).min() < 0.82 and 1.18 < (w / 100).max() <= 1.2
    cx, cy = 0.5 * (out[:, 0] + out[:, 2]), 0.5 * (out[:, 1] + out[:, 3])
    assert np.abs(cx - 150).max() <= 10 and np.abs(cx - 150).max() > 9
    assert np.abs(cy - 150).max() <= 20


def test_photometric_ops_known_answers():
    rng = np.random.default_rng(1)
    img = rng.integers(40, 215, size=(64, 64, 3), dtype=np.uint8)
    same = color_jitter(img, rng, brightness=0, contrast=0, saturation=0, channel_gain=0)
    assert np.abs(same.astype(int) - img).max() <= 1
    flat = np.full((128, 128, 3), 128, np.uint8)
    noisy = gaussian_noise(flat, rng, 5.0).astype(float)
    assert noisy.std() == pytest.approx(5.0, rel=0.05) and abs(noisy.mean() - 128) < 0.2
    assert gaussian_blur(img, 1.5).std() < 0.6 * img.std()


def test_augment_is_deterministic_and_flip_maps_the_label():
    rng0 = np.random.default_rng(2)
    img = rng0.integers(0, 255, size=(100, 120, 3), dtype=np.uint8)
    box = np.array([10.0, 10.0, 90.0, 90.0])
    R = geometry.euler_deg_to_matrix([10.0, 30.0, -20.0])
    cfg = AugmentConfig(flip=True)
    a = augment_sample(img, box, R, 32, np.random.default_rng(7), cfg)
    b = augment_sample(img, box, R, 32, np.random.default_rng(7), cfg)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    # Geometry only, no jitter: the output is the crop or its mirror, with the matching label.
    plain = AugmentConfig(shift=0.0, zoom=(1.0, 1.0), flip=True, jitter_p=0, blur_p=0, noise_p=0)
    ref = crop.crop(img, box, 32)
    seen = set()
    for seed in range(20):
        out, R_out = augment_sample(img, box, R, 32, np.random.default_rng(seed), plain)
        flipped = not np.allclose(R_out, R)
        seen.add(flipped)
        np.testing.assert_array_equal(out, ref[:, ::-1] if flipped else ref)
        if flipped:
            np.testing.assert_allclose(R_out, flip_pose(R))
            e = geometry.matrix_to_euler_deg(R_out)
            np.testing.assert_allclose(e, [10, -30, 20], atol=1e-9)
    assert seen == {True, False}


def test_augment_without_flip_keeps_the_label_and_changes_pixels():
    img = np.random.default_rng(3).integers(0, 255, size=(80, 80, 3), dtype=np.uint8)
    R = geometry.euler_deg_to_matrix([5.0, 5.0, 5.0])
    outs = [augment_sample(img, None, R, 40, np.random.default_rng(s)) for s in range(5)]
    assert all(np.array_equal(o[1], R) for o in outs)
    assert all(o[0].shape == (40, 40, 3) and o[0].dtype == np.uint8 for o in outs)
    assert not np.array_equal(outs[0][0], outs[1][0])


# ---------------------------------------------------------------- torch Dataset
def test_torch_dataset_items(tmp_path):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from asgpose.datasets.torch_dataset import PoseDataset

    img = _write_image(tmp_path / "a", w=50, h=40, ext=".png")
    R = geometry.euler_deg_to_matrix([1.0, 2.0, 3.0])
    box = np.array([5.0, 5.0, 45.0, 35.0])
    recs = [PoseRecord(tmp_path / "a.png", R, 2.0, box, "a"),
            PoseRecord(tmp_path / "a.png", None, 7.0, None, "b")]
    ds = PoseDataset(recs, size=32)
    x, Rt = ds[0]
    assert x.shape == (3, 32, 32) and x.dtype == torch.float32 and Rt.dtype == torch.float32
    np.testing.assert_allclose(x.numpy(), preprocess.to_input(crop.crop(img, box, 32))[0])
    np.testing.assert_allclose(Rt.numpy(), R, atol=1e-7)
    x1, R1 = ds[1]
    np.testing.assert_allclose(x1.numpy(), preprocess.to_input(crop.crop(img, np.array(
        [0.0, 0.0, 50.0, 40.0]), 32))[0])
    assert torch.isnan(R1).all()
    aug = PoseDataset(recs, size=32, augment=AugmentConfig(), seed=5)
    first = aug[0][0]
    assert torch.equal(first, aug[0][0])  # reproducible per (seed, epoch, index)
    aug.set_epoch(1)
    assert not torch.equal(first, aug[0][0])


# ---------------------------------------------------------------- real fixtures
def test_fixture_aflw2000_boxes():
    d = shared_path("data", "pose-fixtures", "aflw2000-16")
    recs = read_dataset(d, "aflw2000")
    assert len(recs) == 16
    for r in recs:
        m = sio.loadmat(str(d / f"{r.name}.mat"))
        pt2d = m["pt2d"].T
        assert pt2d.shape in ((21, 2), (23, 2))
        np.testing.assert_allclose(r.box, crop.landmark_crop_box(pt2d, (450, 450)))
        np.testing.assert_allclose(r.euler_deg, np.rad2deg(m["Pose_Para"][0, :3]), atol=1e-4)
        assert 0 <= r.box[0] < r.box[2] <= 450 and 0 <= r.box[1] < r.box[3] <= 450
    yaws = sorted(r.yaw_deg for r in recs)
    assert yaws[0] == pytest.approx(-54.7, abs=0.05) and yaws[-1] == pytest.approx(70.9, abs=0.05)


def test_fixture_aflw_yaw_val():
    recs = read_dataset(shared_path("data", "aflw-yaw-val"), "aflw-yaw")
    assert len(recs) == 6000
    y = np.array([r.yaw_deg for r in recs])
    assert -99 <= y.min() < -98 and 98 < y.max() <= 99
    assert recs[0].image.exists() and load_image(recs[0]).shape == (120, 120, 3)


def test_readers_do_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, asgpose.datasets, asgpose.datasets.augment; "
            "[asgpose.datasets.canonical_format(f) for f in asgpose.datasets.FORMATS]; "
            "import asgpose.datasets.w300lp, asgpose.datasets.biwi, asgpose.datasets.csvfolder, "
            "asgpose.datasets.aflw_yaw, asgpose.datasets.opal23; "
            "sys.exit('torch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_format_aliases():
    assert canonical_format("300W-LP") == "300wlp"
    assert canonical_format("aflw-yaw-val") == "aflw-yaw"
    assert canonical_format(" BIWI ") == "biwi" and canonical_format("panoptic") == "opal23"


def test_image_size_falls_back_to_decoding_and_reports_missing(tmp_path):
    img = np.zeros((7, 9, 3), np.uint8)
    assert cv2.imwrite(str(tmp_path / "a.bmp"), img)
    assert image_size(tmp_path / "a.bmp") == (9, 7)
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0\x00")  # truncated header
    with pytest.raises(FileNotFoundError, match="cannot read image"):
        image_size(tmp_path / "bad.jpg")


def test_csv_short_row_is_a_clear_error(tmp_path):
    (tmp_path / "labels.csv").write_text("pitch,yaw,roll,image\n1,2,3\n")
    with pytest.raises(ValueError, match=r"labels.csv:2: empty 'image'"):
        read_dataset(tmp_path, "csv")


def test_box_or_image_is_the_whole_image_without_a_box():
    img = np.zeros((40, 50, 3), np.uint8)
    assert crop.box_or_image(None, img).tolist() == [0.0, 0.0, 50.0, 40.0]
    b = crop.box_or_image(np.array([1, 2, 3, 4], np.int32), img)
    assert b.dtype == np.float64 and b.tolist() == [1.0, 2.0, 3.0, 4.0]
