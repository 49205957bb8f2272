"""Synthetic data engine: determinism, worker invariance, CSV round trip, split disjointness."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from asgpose import crop, geometry
from asgpose.synth import engine, poses, scene
from asgpose.synth.engine import DatasetSpec, HeadSource, render_sample, write_dataset


@pytest.fixture(autouse=True)
def _one_thread():
    import cv2

    cv2.setNumThreads(1)


def test_same_seed_same_image_and_label():
    a = render_sample(3, seed=7, size=64, heads=HeadSource())
    b = render_sample(3, seed=7, size=64, heads=HeadSource())
    assert a.image.shape == (64, 64, 3) and a.image.dtype == np.uint8
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.R, b.R)
    c = render_sample(3, seed=8, size=64, heads=HeadSource())
    assert not np.array_equal(a.image, c.image)


def test_label_is_a_rotation_generated_by_the_stored_angles():
    for i in range(6):
        s = render_sample(i, seed=1, size=48, heads=HeadSource())
        assert np.allclose(s.R @ s.R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(s.R) == pytest.approx(1.0)
        # pose_frame="apparent": the sampled angles are the label of the crop.
        assert np.allclose(geometry.euler_deg_to_matrix(s.angles), s.R, atol=1e-9)


@pytest.mark.slow
def test_dataset_is_identical_for_any_worker_count(tmp_path):
    spec = DatasetSpec(n=40, seed=5, size=48, shard_size=16)
    m1 = write_dataset(tmp_path / "w1", spec, workers=1)
    m2 = write_dataset(tmp_path / "w2", spec, workers=2)
    assert m1 == m2 and m1["shards"] == ["shard_00000", "shard_00001", "shard_00002"]
    f1 = sorted(p.relative_to(tmp_path / "w1") for p in (tmp_path / "w1").rglob("*") if p.is_file())
    f2 = sorted(p.relative_to(tmp_path / "w2") for p in (tmp_path / "w2").rglob("*") if p.is_file())
    assert f1 == f2 and len([p for p in f1 if p.suffix == ".jpg"]) == 40
    for rel in f1:
        assert (tmp_path / "w1" / rel).read_bytes() == (tmp_path / "w2" / rel).read_bytes(), rel
    man = json.loads((tmp_path / "w1" / "manifest.json").read_text())
    assert man["complete"] is True and man["n"] == 40 and man["version"] == engine.VERSION


def test_labels_round_trip_through_the_generic_csv_reader(tmp_path):
    from asgpose.datasets import read_dataset

    spec = DatasetSpec(n=20, seed=2, size=48, shard_size=8)
    write_dataset(tmp_path, spec, workers=1)
    recs = read_dataset(tmp_path, "csv")
    assert len(recs) == 20
    for rec in recs:
        assert rec.image.is_file() and rec.box is None
        index = int(rec.image.stem)
        s = render_sample(index, seed=2, size=48, heads=HeadSource())
        assert geometry.geodesic_deg(rec.R, s.R) < 1e-4
    # The Euler columns generate the same matrix as the r columns.
    for _, row in engine.iter_dataset_rows(tmp_path):
        ang = [float(row[k]) for k in ("pitch", "yaw", "roll")]
        assert np.allclose(geometry.euler_deg_to_matrix(ang), engine.row_matrix(row), atol=1e-6)


def test_resume_skips_complete_shards_and_redoes_broken_ones(tmp_path):
    spec = DatasetSpec(n=24, seed=3, size=32, shard_size=8)
    write_dataset(tmp_path, spec)
    keep = (tmp_path / "shard_00000" / "labels.csv").stat().st_mtime_ns
    before = (tmp_path / "shard_00001" / "000000009.jpg").read_bytes()
    (tmp_path / "shard_00001" / "labels.csv").unlink()  # as if killed before it was complete
    seen = []
    write_dataset(tmp_path, spec, progress=seen.append)
    assert sum(seen) == 24
    assert (tmp_path / "shard_00000" / "labels.csv").stat().st_mtime_ns == keep
    assert (tmp_path / "shard_00001" / "000000009.jpg").read_bytes() == before
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(engine.ManifestMismatch, match="seed"):
        write_dataset(tmp_path, DatasetSpec(n=24, seed=4, size=32, shard_size=8))


def test_val_split_never_shares_seeds_or_identities_with_train():
    def states(fn, split, n):
        return {tuple(fn(s, i, split).generate_state(4)) for s in range(3) for i in range(n)}

    train = states(engine.sample_seed_sequence, "train", 4000)
    val = states(engine.sample_seed_sequence, "val", 4000)
    assert len(train) == len(val) == 12000 and not train & val
    tid = states(engine.identity_seed_sequence, "train", 500)
    vid = states(engine.identity_seed_sequence, "val", 500)
    assert not tid & vid and not (tid | vid) & (train | val)
    a = render_sample(0, seed=0, size=48, split="train", heads=HeadSource())
    b = render_sample(0, seed=0, size=48, split="val", heads=HeadSource())
    assert not np.array_equal(a.image, b.image)
    with pytest.raises(ValueError):
        engine.sample_seed_sequence(0, 0, "dev")


def _trunc_normal_tail(x: float, sigma: float, limit: float) -> float:
    """P(|N(0, sigma)| > x | |N| <= limit)."""
    cdf = lambda v: math.erf(v / (sigma * math.sqrt(2)))  # noqa: E731 - P(|N| <= v)
    return (cdf(limit) - cdf(x)) / cdf(limit)


@pytest.mark.parametrize("name", sorted(poses.POSE_PRIORS))
def test_pose_prior_matches_its_documented_density(name):
    P = poses.sample_poses(100_000, np.random.default_rng(0), poses.pose_prior(name))
    for k, prior in enumerate(poses.pose_prior(name)):
        a = np.abs(P[:, k])
        assert a.max() <= prior.limit
        for x in (15.0, 45.0, 75.0):
            want = (prior.uniform_weight * (prior.limit - x) / prior.limit
                    + (1 - prior.uniform_weight) * _trunc_normal_tail(x, prior.sigma, prior.limit))
            assert (a > x).mean() == pytest.approx(want, abs=0.006), (k, x)
    # Profiles are covered: a fifth of the samples beyond 60 deg of yaw, some beyond 90.
    assert 0.18 < (np.abs(P[:, 1]) > 60).mean() < 0.24
    assert (np.abs(P[:, 1]) > 90).mean() > 0.02
    # Tilts past 45 deg of pitch: 13 % in the wide prior, 4 % in the photo one, 22 % flat.
    assert (np.abs(P[:, 0]) > 45).mean() == pytest.approx(
        {"wide": 0.13, "photo": 0.04, "flat-pitch": 0.22}[name], abs=0.01)


def test_a_pose_prior_is_named_in_the_manifest_unless_it_is_the_default(tmp_path):
    assert "pose_prior" not in engine.DatasetSpec(n=1, seed=0, size=32).manifest()
    spec = engine.DatasetSpec(n=1, seed=0, size=32, pose_prior="photo")
    assert spec.manifest()["pose_prior"] == "photo"
    with pytest.raises(ValueError, match="wide, photo, flat-pitch"):
        engine.DatasetSpec(n=1, seed=0, size=32, pose_prior="studio").manifest()
    # The same sample index, a pose from the other prior: the prior reaches the renderer.
    a = engine.render_sample(3, 0, 32)
    b = engine.render_sample(3, 0, 32, pose_prior="photo")
    assert not np.allclose(a.angles, b.angles)
    want = poses.sample_pose(engine.sample_rng(0, 3), poses.PHOTO_POSE_PRIOR)
    np.testing.assert_allclose(b.angles, want)



def test_features_left_out_are_named_in_the_manifest_and_checked():
    assert "without" not in engine.DatasetSpec(n=1, seed=0, size=32).manifest()
    spec = engine.DatasetSpec(n=1, seed=0, size=32, without=("headwear", "background-light"))
    assert spec.manifest()["without"] == ["background-light", "headwear"]
    with pytest.raises(ValueError, match="unknown feature to leave out: hats"):
        engine.DatasetSpec(n=1, seed=0, size=32, without=("hats",)).manifest()
    with pytest.raises(ValueError, match="hats"):
        HeadSource(without=("hats",))


def test_without_headwear_the_same_people_go_bare(makehuman_dir):
    """Identity 3 of train seed 0 wears headphones in VERSION 9, identity 0 nothing."""
    v9 = HeadSource(str(makehuman_dir), version="9")
    bare = HeadSource(str(makehuman_dir), version="9", without=("headwear",))
    worn, off = v9.get(0, 3), bare.get(0, 3)
    assert worn.meta["headwear"] is not None and off.meta.get("headwear") is None
    assert worn.name == off.name  # the same skin, hair and brows
    assert len(off.vertices) < len(worn.vertices)
    a, b = v9.get(0, 0), bare.get(0, 0)
    assert a.meta["headwear"] is None and np.array_equal(a.vertices, b.vertices)


def test_without_background_light_only_the_light_changes(makehuman_dir):
    v9 = HeadSource(str(makehuman_dir), version="9")
    flat = HeadSource(str(makehuman_dir), version="9", without=("background-light",))
    moved = 0
    for i in range(4):
        a, b = render_sample(i, 0, 64, heads=v9), render_sample(i, 0, 64, heads=flat)
        assert np.array_equal(a.R, b.R) and np.array_equal(a.points, b.points)
        moved += not np.array_equal(a.image, b.image)
    assert moved >= 3

def test_detector_framing_agrees_with_the_protocol_crop_without_jitter():
    pts = np.array([[100.0, 120.0], [160.0, 110.0], [130.0, 200.0], [np.nan, np.nan]])
    face = crop.landmark_box(pts)
    det = scene.clean_detection_box(face)
    got = crop.crop_box_from_detection(det)
    lm = crop.landmark_crop_box(pts)
    side = max(lm[2] - lm[0], lm[3] - lm[1])
    assert got[2] - got[0] == pytest.approx(side) and got[3] - got[1] == pytest.approx(side)
    assert np.allclose([(got[0] + got[2]) / 2, (got[1] + got[3]) / 2],
                       [(lm[0] + lm[2]) / 2, (lm[1] + lm[3]) / 2])


def test_detector_jitter_stays_within_its_bounds():
    rng = np.random.default_rng(1)
    box = np.array([0.0, 0.0, 100.0, 100.0])
    for _ in range(500):
        j = scene.jitter_detection_box(box, rng)
        area = (j[2] - j[0]) * (j[3] - j[1])
        assert 0.9 ** 2 * 1e4 - 1e-6 <= area <= 1.1 ** 2 * 1e4 + 1e-6
        assert abs((j[0] + j[2]) / 2 - 50) <= 7.0 + 1e-9
        assert abs((j[1] + j[3]) / 2 - 50) <= 7.0 + 1e-9


def test_samples_mix_both_framings():
    framings = [render_sample(i, 0, 32, heads=HeadSource()).meta["framing"] for i in range(24)]
    assert {"landmark", "detector"} <= set(framings)


def test_makehuman_sample_is_deterministic(makehuman_dir):
    a = render_sample(17, 11, 96, heads=HeadSource(makehuman_dir))
    b = render_sample(17, 11, 96, heads=HeadSource(makehuman_dir))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.R, b.R)
    assert a.image.std() > 10  # a picture, not a blank frame


def test_crop_parts_outside_the_camera_frame_are_black():
    from asgpose.synth.camera import perspective_camera

    cam = perspective_camera(100, 100, 60)
    img = np.full((100, 100, 3), 200, np.uint8)
    out = engine._black_outside_frame(img, np.array([-50.0, 0.0, 50.0, 100.0]), cam)
    assert (out[:, :50] == 0).all() and (out[:, 50:] == 200).all()
    same = engine._black_outside_frame(img, np.array([10.0, 10.0, 90.0, 90.0]), cam)
    assert same is img


@pytest.mark.slow
def test_makehuman_dataset_is_identical_for_any_worker_count(makehuman_dir, tmp_path):
    spec = DatasetSpec(n=6, seed=9, size=32, shard_size=3, assets=str(makehuman_dir))
    write_dataset(tmp_path / "w1", spec, workers=1)
    write_dataset(tmp_path / "w2", spec, workers=2)
    files = sorted(p.relative_to(tmp_path / "w1") for p in (tmp_path / "w1").rglob("*.*"))
    assert len([f for f in files if f.suffix == ".jpg"]) == 6
    for rel in files:
        assert (tmp_path / "w1" / rel).read_bytes() == (tmp_path / "w2" / rel).read_bytes(), rel


def test_a_worker_that_cannot_start_is_one_error_not_a_hang(tmp_path):
    # A pool whose initializer raises starts new workers for ever: run it in a child process
    # with a deadline, so that a regression fails here instead of hanging the suite.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from asgpose.synth.engine import DatasetSpec, WorkerStartError, write_dataset\n"
        "if __name__ == '__main__':\n"
        f"    spec = DatasetSpec(n=64, seed=0, size=32, assets={str(tmp_path / 'no-assets')!r})\n"
        "    try:\n"
        f"        write_dataset({str(tmp_path / 'out')!r}, spec, workers=2)\n"
        "    except WorkerStartError as e:\n"
        "        print(e)\n"
        "        sys.exit(3)\n"
    )
    script = tmp_path / "run.py"
    script.write_text(code)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 3, r.stderr[-2000:]
    assert r.stdout.startswith("a rendering worker could not start: FileNotFoundError")
    assert "Traceback" not in r.stderr  # the workers print nothing either
    assert not (tmp_path / "out" / "manifest.json").read_text().count('"complete": true')
