"""Engine versions: VERSIONS 4 and 5 still render as they did; VERSION 5 changes only the
heads, VERSION 6 the heads and the body under them, VERSION 7 the crop, VERSION 8 headwear and
the light, VERSION 9 (the default) shadows, VERSION 10 the lens.

Stills are held to fingerprints (``tests/data/synth_stills.json``: the label and the 8x8 block
means of the image), not to bytes, because the same code rounds a few pixels differently on
another CPU: on the AMD EPYC of 2026-12-21, ``train/0/0/64`` came out with other bytes in all
four versions, from today's code and from commit 5c03147 alike, while the other 12 stills kept
the byte hashes of their introducing commits. ``scripts/pin_synth_stills.py`` wrote the
fingerprints from that code. Heads, labels and clips keep exact hashes: every machine so far
reproduced them bit for bit. Those were computed from the code before VERSION 5 existed (commit
5c03147, engine VERSION "4" then the default), with numpy 2 / numba / OpenCV 5.1 of this
project's venv.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from asgpose.synth import engine
from asgpose.synth.engine import DatasetSpec, HeadSource, render_sample, write_dataset
from tests.conftest import REPO, load_script

_pin = load_script(REPO / "scripts" / "pin_synth_stills.py")
STILLS, parse_thumbnail, still_key, thumbnail, thumbnail_hex = (
    _pin.STILLS, _pin.parse_thumbnail, _pin.still_key, _pin.thumbnail, _pin.thumbnail_hex)

#: version -> "split/seed/index/size" -> {"thumbnail": hex, "R": 9 floats}.
FINGERPRINTS = json.loads((Path(__file__).parent / "data" / "synth_stills.json").read_text())
#: A real engine change moves block means by more: VERSION 5's new heads moved those of
#: val/3/7/96 by up to 5 levels, 0.54 on average. Rounding on another CPU flips a few pixels.
THUMB_MAX, THUMB_MEAN = 3.0, 0.2

#: sha256 of vertices + normals + face point ids + landmarks of VERSION 4 heads.
V4_HEADS = {
    "sample_rng11": "3474a893ea09a36cbe9f430213cda62286208effd93a23cbf12bff4618d61f4a",
    "neutral": "4506706b5e31de29952507f79caab7b9379684900d8a9737c96b6e453f20bce6",
    "video_head": "59b777436c716c3966067ef389017bbe2fefca3371bc5f41f7048231cb735039",
}
#: labels.csv of DatasetSpec(n=4, seed=1, size=32, shard_size=4), and the ground truth of
#: make_video(seconds=0.3, fps=10, size=(96, 72), seed=2) (the JPEG and mp4 bytes depend on
#: the codec libraries, so they are left out).
V4_LABELS = "9312afabfee6483a53491da3afebb373c42cd522eeb0acf238a2392a23096c87"
V4_VIDEO_GT = "d6e8aaab194a6e85f255d2fe31eaed1c645916fba71178c3b9cf2a30d5a3b4e9"


@pytest.fixture(autouse=True)
def _one_thread():
    import cv2

    cv2.setNumThreads(1)


def _sha(*parts: bytes) -> str:
    return hashlib.sha256(b"".join(parts)).hexdigest()


def _head_hash(inst) -> str:
    return _sha(inst.vertices.tobytes(), inst.normals.tobytes(), inst.face_points.tobytes(),
                str(sorted(inst.landmarks.items())).encode())


def _assert_stills(heads: HeadSource, version: str) -> dict:
    """Render the pinned stills with ``heads`` and hold them to ``version``'s fingerprints."""
    got = {}
    for split, seed, index, size in STILLS:
        key = still_key(split, seed, index, size)
        s = render_sample(index, seed, size, split, heads=heads)
        want = FINGERPRINTS[version][key]
        np.testing.assert_allclose(s.R.ravel(), want["R"], atol=1e-9, err_msg=key)
        # Both sides rounded alike, so that the same bytes give a difference of 0.
        diff = np.abs(parse_thumbnail(thumbnail_hex(s.image)) - parse_thumbnail(want["thumbnail"]))
        assert diff.max() <= THUMB_MAX and diff.mean() <= THUMB_MEAN, (
            f"{key}: block means moved by up to {diff.max():.1f} (mean {diff.mean():.2f})")
        got[(split, seed, index, size)] = s
    return got


def test_fingerprints_cover_every_version_and_catch_a_change():
    assert set(FINGERPRINTS) == set(engine.ENGINE_VERSIONS)
    assert all(set(v) == {still_key(*k) for k in STILLS} for v in FINGERPRINTS.values())
    # The tolerance tells versions apart: each neighbour pair differs beyond it on some still.
    for a, b in zip(engine.ENGINE_VERSIONS[:-1], engine.ENGINE_VERSIONS[1:], strict=True):
        worst = max(np.abs(parse_thumbnail(FINGERPRINTS[a][k]["thumbnail"])
                           - parse_thumbnail(FINGERPRINTS[b][k]["thumbnail"])).mean()
                    for k in FINGERPRINTS[a])
        assert worst > 2 * THUMB_MEAN, (a, b, worst)


def test_thumbnail_is_the_block_mean():
    img = np.zeros((16, 8, 3), np.uint8)
    img[:2, :1] = 255  # one block of 2x1 pixels at the top left
    t = thumbnail(img)
    assert t.shape == (8, 8, 3) and t[0, 0, 0] == 255 and t.sum() == 255 * 3
    with pytest.raises(ValueError, match="multiple"):
        thumbnail(np.zeros((10, 8, 3), np.uint8))


def test_version4_stills_render_as_pinned_and_deterministically(makehuman_dir):
    heads = HeadSource(str(makehuman_dir), version="4")
    got = _assert_stills(heads, "4")
    # On one machine a still is a pure function of its key, byte for byte.
    split, seed, index, size = STILLS[0]
    again = render_sample(index, seed, size, split, heads=HeadSource(str(makehuman_dir),
                                                                       version="4"))
    assert np.array_equal(again.image, got[STILLS[0]].image)


def test_version4_heads_dataset_and_video_labels_are_identical(makehuman_dir, tmp_path):
    from asgpose.synth.makehuman import RECIPES, load_assets
    from asgpose.synth.video import VIDEO_TAG, make_video

    mh = load_assets(str(makehuman_dir))
    v4 = RECIPES["4"]
    meta = {"skin": mh.skins[0], "hair": "short02", "eyebrows": mh.eyebrows[0],
            "eye_color": "brown_eye", "neck": "fade"}
    got = {"sample_rng11": _head_hash(mh.sample(np.random.default_rng(11), recipe=v4)),
           "neutral": _head_hash(mh.build({}, meta, recipe=v4)),
           "video_head": _head_hash(HeadSource(str(makehuman_dir), version="4")
                                    .get(2, VIDEO_TAG * 16, "test"))}
    assert got == V4_HEADS
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="4"))
    assert man["version"] == "4" and "head_frame" not in man
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS
    gt = make_video(tmp_path / "v.mp4", seconds=0.3, fps=10, size=(96, 72), seed=2,
                    assets=str(makehuman_dir), engine_version="4")
    assert _sha(gt.read_bytes()) == V4_VIDEO_GT


def test_version5_changes_only_the_heads(makehuman_dir):
    a = render_sample(3, 0, 48, heads=HeadSource(str(makehuman_dir), version="4"))
    b = render_sample(3, 0, 48, heads=HeadSource(str(makehuman_dir), version="5"))
    assert not np.array_equal(a.image, b.image)
    # Same pose, framing choice and effects: the draws do not depend on the version.
    assert np.array_equal(a.R, b.R) and a.meta["framing"] == b.meta["framing"]
    assert a.meta["head"] == b.meta["head"]
    # The procedural test head is the same in every version.
    p4 = render_sample(3, 0, 32, heads=HeadSource(None, version="4"))
    p5 = render_sample(3, 0, 32, heads=HeadSource(None, version="5"))
    assert np.array_equal(p4.image, p5.image)
    with pytest.raises(ValueError, match="engine version"):
        HeadSource(None, version="3")


def test_version5_manifest_refuses_the_old_version5_folders(tmp_path):
    """A reverted VERSION 5 (the farther camera of EXPERIMENTS.md's v5 run) wrote manifests
    with version "5" too; resuming such a folder must fail, not mix two renderers."""
    import json

    spec = DatasetSpec(n=2, seed=0, size=32, shard_size=2)
    old = {k: v for k, v in spec.manifest().items() if k != "head_frame"}
    (tmp_path / "manifest.json").write_text(json.dumps({**old, "complete": True}))
    with pytest.raises(engine.ManifestMismatch, match="head_frame"):
        write_dataset(tmp_path, spec)


#: VERSION 5, the same heads, dataset and clip as the V4_* hashes above,
#: computed from commit ffee6cd (before issue 19 split makehuman.py and gave raster.py's passes
#: 1 and 3 one scan), with the same toolchain.
V5_HEADS = dict(zip(V4_HEADS, (
    "ac11e1a23479b2b6f7d0cc9b5d96f7440240bbcbface4dc99a6b19fa5578a587",
    "7a6a0fc786c86ca0d478edd0f060f222f527a960bc67474331d18296ed100735",
    "3062f50b1706b85efbb9c841bd04bdf856f9a10d3d13e6394257e88ed5388cc6",
), strict=True))
#: labels.csv holds the drawn poses only, and every version draws them alike: V4_LABELS again.
V5_LABELS = V4_LABELS
V5_VIDEO_GT = "579db7cf8845ec8c09d52dcf9d995f932a5d29c3298327df3c582bfd38888420"


def test_version5_stills_heads_dataset_and_video_are_identical(makehuman_dir, tmp_path):
    from asgpose.synth.makehuman import RECIPES, load_assets
    from asgpose.synth.video import VIDEO_TAG, make_video

    # VERSION 5 by name, not as the default: the hashes still hold once a later one is default.
    assets, recipe = str(makehuman_dir), RECIPES["5"]
    heads = HeadSource(assets, version="5")
    _assert_stills(heads, "5")
    mh = load_assets(assets)
    bare = dict(skin=mh.skins[0], hair="short02", eyebrows=mh.eyebrows[0],
                eye_color="brown_eye", neck="fade")
    instances = {"sample_rng11": mh.sample(np.random.default_rng(11), recipe=recipe),
                 "neutral": mh.build({}, bare, recipe=recipe),
                 "video_head": heads.get(2, VIDEO_TAG * 16, "test")}
    assert {name: _head_hash(inst) for name, inst in instances.items()} == V5_HEADS
    spec = DatasetSpec(n=4, seed=1, size=32, shard_size=4, assets=assets, version="5")
    manifest = write_dataset(tmp_path / "d", spec)
    assert (manifest["version"], manifest["head_frame"]) == ("5", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V5_LABELS
    clip_gt = make_video(tmp_path / "v.mp4", seconds=0.3, fps=10, size=(96, 72), seed=2,
                         assets=assets, engine_version="5")
    assert _sha(clip_gt.read_bytes()) == V5_VIDEO_GT


#: VERSION 6 (upper body, clothing, facial variety): a head of ``sample(default_rng(11))`` and
#: its painted skin map, with the same toolchain.
#: Recomputed after issue 22's speed-up and strand facial hair (no shipped model used VERSION 6
#: yet): the skin is painted at 256 px with other noise draws, beards are strands on a matt
#: material, and the neck's turn is one numba pass (float rounding). The head's geometry
#: (V6_HEAD) is the introducing commit's, b99d5bc.
V6_HEAD = "5ac34204a292b9ca036d4ade77f593d795b27e1522c7b5a70f8676dd2529f0d7"
V6_SKIN = "09cdeaf514a55d6d7158782b10e329ff0c9aa383dd2e9f514df3a3525631c881"


def test_version6_renders_identically(makehuman_dir, tmp_path):
    from asgpose.synth.makehuman import RECIPES, load_assets

    heads = HeadSource(str(makehuman_dir), version="6")
    _assert_stills(heads, "6")
    inst = load_assets(str(makehuman_dir)).sample(np.random.default_rng(11), recipe=RECIPES["6"])
    assert (_head_hash(inst), _sha(inst.materials[0].texture.tobytes())) == (V6_HEAD, V6_SKIN)
    # Labels hold the drawn poses, which every version draws alike.
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="6"))
    assert (man["version"], man["head_frame"]) == ("6", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


def test_version7_renders_identically(makehuman_dir, tmp_path):
    heads = HeadSource(str(makehuman_dir), version="7")
    got = _assert_stills(heads, "7")
    # VERSION 6's labels: only the crop changed.
    six = HeadSource(str(makehuman_dir), version="6")
    for key, s in got.items():
        assert np.array_equal(s.R, render_sample(key[2], key[1], key[3], key[0], heads=six).R)
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="7"))
    assert (man["version"], man["head_frame"]) == ("7", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


def test_version8_adds_headwear_and_keeps_version7s_people(makehuman_dir, tmp_path):
    from asgpose.synth import headwear

    heads = HeadSource(str(makehuman_dir), version="8")
    got = _assert_stills(heads, "8")
    seven = HeadSource(str(makehuman_dir), version="7")
    for key, s in got.items():  # the same labels: only heads and light changed
        assert np.array_equal(s.R, render_sample(key[2], key[1], key[3], key[0], heads=seven).R)
    bare = worn = None
    for identity in range(40):
        inst = heads.get(0, identity, "val")
        if inst.meta["headwear"] is None and bare is None:
            bare = identity
        elif inst.meta["headwear"] is not None and inst.meta["headwear"].kind != "headphones":
            worn = identity
        if bare is not None and worn is not None:
            break
    # Without headwear, VERSION 8's person is VERSION 7's, vertex for vertex.
    a, b = heads.get(0, bare, "val"), seven.get(0, bare, "val")
    assert np.array_equal(a.vertices, b.vertices) and len(a.materials) == len(b.materials)
    # With a hat: a cloth crown above the rim, and no hair face reaching inside it.
    a, b = heads.get(0, worn, "val"), seven.get(0, worn, "val")
    assert len(a.materials) > len(b.materials) and a.materials[-1].kind == "cloth"
    hair = [k for k, m in enumerate(a.materials) if m.kind == "hair"]
    if hair:
        assert (np.isin(a.face_material, hair).sum()
                < np.isin(b.face_material, [k for k, m in enumerate(b.materials)
                                            if m.kind == "hair"]).sum())
    assert isinstance(a.meta["headwear"], headwear.Headwear)
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="8"))
    assert (man["version"], man["head_frame"]) == ("8", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


def test_version9_is_the_default_and_only_takes_light_away_from_version8(makehuman_dir,
                                                                         tmp_path):
    assert engine.VERSION == "9" and engine.ENGINE_VERSIONS[:6] == ("4", "5", "6", "7", "8", "9")
    heads = HeadSource(str(makehuman_dir))
    assert heads.version == "9"
    got = _assert_stills(heads, "9")
    eight = HeadSource(str(makehuman_dir), version="8")
    for key, s in got.items():  # the same labels and points: only the shading changed
        e = render_sample(key[2], key[1], key[3], key[0], heads=eight)
        assert np.array_equal(s.R, e.R) and np.array_equal(s.points, e.points)
    # The same people, and the same scene without effects and occluders: shadows and ambient
    # occlusion only take light away, so no pixel gets brighter (1 level of rounding), and
    # some get much darker.
    darker = 0
    for index in (0, 5, 40, 77):
        a = render_sample(index, 0, 64, heads=heads, effects=False, occluder_p=0.0).image
        b = render_sample(index, 0, 64, heads=eight, effects=False, occluder_p=0.0).image
        assert np.array_equal(heads.get(0, index // engine.SAMPLES_PER_IDENTITY).vertices,
                              eight.get(0, index // engine.SAMPLES_PER_IDENTITY).vertices)
        assert (a.astype(int) - b.astype(int)).max() <= 1
        darker += int(((b.astype(int) - a.astype(int)) > 20).sum())
    assert darker > 100
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir)))
    assert (man["version"], man["head_frame"]) == ("9", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


def test_version10_sees_version9s_samples_through_distorting_lenses(makehuman_dir, tmp_path):
    from asgpose.synth import lens, scene

    heads = HeadSource(str(makehuman_dir), version="10")
    got = _assert_stills(heads, "10")
    nine = HeadSource(str(makehuman_dir), version="9")
    for key, s in got.items():  # the same labels: the lens moves pixels, not the pose
        assert np.array_equal(s.R, render_sample(key[2], key[1], key[3], key[0], heads=nine).R)
    bent = 0
    for index in range(8):
        cam, _ = scene.sample_camera(engine.sample_rng(0, index))
        d = lens.sample_distortion(engine.lens_rng(0, index), cam)
        a = render_sample(index, 0, 64, heads=heads, effects=False, occluder_p=0.0)
        b = render_sample(index, 0, 64, heads=nine, effects=False, occluder_p=0.0)
        if d is None:  # a corrected lens: VERSION 9's sample, byte for byte
            assert np.array_equal(a.image, b.image) and np.array_equal(a.points, b.points)
            continue
        bent += 1
        # The same scene, a little bent: pixels and points move, by a few at most.
        assert not np.array_equal(a.image, b.image)
        moved = np.nanmax(np.abs(a.points - b.points))
        assert 0.0 < moved < 3.0, (index, moved)
    assert 0 < bent < 8
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="10"))
    assert man["version"] == "10"
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


def test_version11_is_version9_with_its_shadows_tested_per_pixel(makehuman_dir):
    heads = HeadSource(str(makehuman_dir), version="11")
    got = _assert_stills(heads, "11")
    nine = HeadSource(str(makehuman_dir), version="9")
    for key, s in got.items():  # the same samples and labels
        n = render_sample(key[2], key[1], key[3], key[0], heads=nine)
        assert np.array_equal(s.R, n.R) and np.array_equal(s.points, n.points)
    # Only the shadows' edges move: a small share of pixels, some by a lot (a sharp edge where
    # the vertices blurred it over a triangle).
    moved = sharp = 0
    for index in (0, 5, 40, 77):
        a = render_sample(index, 0, 96, heads=heads, effects=False, occluder_p=0.0).image
        b = render_sample(index, 0, 96, heads=nine, effects=False, occluder_p=0.0).image
        d = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
        assert (d > 2).mean() < 0.05
        moved += int((d > 2).sum())
        sharp += int((d > 25).sum())
    assert moved > 50 and sharp > 5


def test_version12_shadows_the_occluders_and_changes_nothing_else(makehuman_dir):
    heads = HeadSource(str(makehuman_dir), version="12")
    got = _assert_stills(heads, "12")
    eleven = HeadSource(str(makehuman_dir), version="11")
    for key, s in got.items():
        e = render_sample(key[2], key[1], key[3], key[0], heads=eleven)
        assert np.array_equal(s.R, e.R) and np.array_equal(s.points, e.points)
        if not s.meta["occluder"]:  # no occluder, no shadow: VERSION 11's bytes
            assert np.array_equal(s.image, e.image), key
    # With an occluder: only darker, near it (train/0/5 holds a hand to the face).
    shaded = 0
    for index in range(12):
        a = render_sample(index, 0, 64, heads=heads, effects=False)
        b = render_sample(index, 0, 64, heads=eleven, effects=False)
        assert a.meta["occluder"] == b.meta["occluder"]
        d = a.image.astype(int) - b.image.astype(int)
        assert d.max() <= 0
        shaded += bool(a.meta["occluder"]) and d.min() < -10
    assert shaded >= 1
