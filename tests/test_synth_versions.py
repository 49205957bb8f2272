"""Engine versions: VERSIONS 4 and 5 still render byte for byte; VERSION 5 changes only the
heads, VERSION 6 (the default) the heads and the body under them.

The hashes were computed from the code before VERSION 5 existed (commit 5c03147, engine
VERSION "4" then the default), with numpy 2 / numba / OpenCV 5.1 of this project's venv: a
different toolchain may round differently, and then the hashes must be recomputed from that
commit, not from the current code.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from asgpose.synth import engine
from asgpose.synth.engine import DatasetSpec, HeadSource, render_sample, write_dataset

#: (split, seed, index, size) -> sha256 of the image bytes + the label (float64, little end.).
V4_STILLS = {
    ("train", 0, 0, 64): "70bff033417420cefbe09291e1ef27340949d3960b4ce77b1bf8c61be415579d",
    ("train", 0, 5, 64): "5076d069c66850f08a7ce87d448b3bbd099dbed682bf50ccc39e09473c396643",
    ("train", 0, 40, 64): "b38ded1f73577b99f927404977d5d9c4c3dc8b136d9ae2dd1c86980525a78642",
    ("val", 3, 7, 96): "6400c9503aeb9da45542a448a6e535a2d64a9d84bf29051fb3cc0d912ea8b396",
}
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


def test_version4_stills_are_byte_identical(makehuman_dir):
    heads = HeadSource(str(makehuman_dir), version="4")
    for (split, seed, index, size), want in V4_STILLS.items():
        s = render_sample(index, seed, size, split, heads=heads)
        assert _sha(s.image.tobytes(), s.R.astype("<f8").tobytes()) == want, (split, index)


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


#: VERSION 5, the same stills, heads, dataset and clip as the V4_* hashes above,
#: computed from commit ffee6cd (before issue 19 split makehuman.py and gave raster.py's passes
#: 1 and 3 one scan), with the same toolchain.
V5_STILLS = dict(zip(V4_STILLS, (
    "c0ce964764ccd8ef73b044540873b87f81b6c9f3c5602c92cd350df7ddf7155e",
    "6c742a2ea07431a288e13ce25b9dcd1ec1e2514ff8abe8560f7d37a70ee28087",
    "5ed47327c5ea6f4b06ca46c7d608144781b4b46eb359c4c200c18c7c84fbcbcf",
    "4dd460245319110d94642755290ce9ae834f5e820c35657da9ed15b956cd5a0a",
), strict=True))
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
    samples = {key: render_sample(key[2], key[1], key[3], key[0], heads=heads)
               for key in V5_STILLS}
    assert {key: _sha(s.image.tobytes(), s.R.astype("<f8").tobytes())
            for key, s in samples.items()} == V5_STILLS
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


#: VERSION 6 (the default: upper body, clothing, facial variety), the same stills as above and
#: a head of ``sample(default_rng(11))`` with its painted skin map, with the same toolchain.
#: Recomputed after issue 22's speed-up and strand facial hair (no shipped model used VERSION 6
#: yet): the skin is painted at 256 px with other noise draws, beards are strands on a matt
#: material, and the neck's turn is one numba pass (float rounding). The head's geometry
#: (V6_HEAD) is the introducing commit's, b99d5bc.
V6_STILLS = dict(zip(V4_STILLS, (
    "78da5575ad6854cf01abedc6dd0bfadcf8a288a22febca62f312d7612adbfa2a",
    "4d36eda63e6c86c284fba73fb00f05b534cf723f1ec571e556f3a4b718c43646",
    "a5527c31a364da44c3b90cfc1365b151520249126d62667e06bb33959b2e0d22",
    "03c0f30d336f7fb47770dc5cf7d2168535624c2eb2c1babf89f57980aa394d65",
), strict=True))
V6_HEAD = "5ac34204a292b9ca036d4ade77f593d795b27e1522c7b5a70f8676dd2529f0d7"
V6_SKIN = "09cdeaf514a55d6d7158782b10e329ff0c9aa383dd2e9f514df3a3525631c881"


def test_version6_renders_identically(makehuman_dir, tmp_path):
    from asgpose.synth.makehuman import RECIPES, load_assets

    heads = HeadSource(str(makehuman_dir), version="6")
    got = {key: render_sample(key[2], key[1], key[3], key[0], heads=heads) for key in V6_STILLS}
    assert {key: _sha(s.image.tobytes(), s.R.astype("<f8").tobytes())
            for key, s in got.items()} == V6_STILLS
    inst = load_assets(str(makehuman_dir)).sample(np.random.default_rng(11), recipe=RECIPES["6"])
    assert (_head_hash(inst), _sha(inst.materials[0].texture.tobytes())) == (V6_HEAD, V6_SKIN)
    # Labels hold the drawn poses, which every version draws alike.
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir), version="6"))
    assert (man["version"], man["head_frame"]) == ("6", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS


#: sha256 of image + label of VERSION 7 stills (the same keys as V4_STILLS).
V7_STILLS = dict(zip(V4_STILLS, (
    "57d98a225eaaa3c5e669eddf38a28c539934bd155aed52299726a398c1ab9b83",
    "bb542bc73704dee74a064271daffddbe38985cbb190968baa61ff0662a6af6dd",
    "5b8a390f09171ef310b78180ac7d92760258f2203f40497451c67f326d6c7a44",
    "7488ee32ab67085ee06cd930b2c708ee67090030b462a2cf15b912ffae666948",
), strict=True))


def test_version7_is_the_default_and_renders_identically(makehuman_dir, tmp_path):
    assert engine.VERSION == "7" and engine.ENGINE_VERSIONS == ("4", "5", "6", "7")
    heads = HeadSource(str(makehuman_dir))
    assert heads.version == "7"
    got = {key: render_sample(key[2], key[1], key[3], key[0], heads=heads) for key in V7_STILLS}
    assert {key: _sha(s.image.tobytes(), s.R.astype("<f8").tobytes())
            for key, s in got.items()} == V7_STILLS
    # VERSION 6's labels: only the crop changed.
    six = HeadSource(str(makehuman_dir), version="6")
    for key, s in got.items():
        assert np.array_equal(s.R, render_sample(key[2], key[1], key[3], key[0], heads=six).R)
    man = write_dataset(tmp_path / "d", DatasetSpec(n=4, seed=1, size=32, shard_size=4,
                                                    assets=str(makehuman_dir)))
    assert (man["version"], man["head_frame"]) == ("7", "canonical")
    assert _sha((tmp_path / "d" / "shard_00000" / "labels.csv").read_bytes()) == V4_LABELS
