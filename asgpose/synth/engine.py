"""Synthetic training data: one labelled crop per ``(seed, split, index)``, and sharded datasets.

Determinism: every random choice of sample ``index`` comes from one generator seeded by
``SeedSequence([SPLIT_TAGS[split], seed, index])``; the head identity it shows comes from
``SeedSequence([SPLIT_TAGS[split], IDENTITY_TAG, seed, identity])`` with
``identity = index // SAMPLES_PER_IDENTITY``. Nothing depends on which process renders what or in
which order, so the images are the same for any number of workers, and train and val never share
a sample seed or a head identity (the split tag is part of every seed).

Dataset on disk (``write_dataset``)::

    OUT/manifest.json                  n, seed, split, size, version, assets hash, shards
    OUT/shard_00000/000000000.jpg ...  n_per_shard crops (S x S JPEG)
    OUT/shard_00000/points.npy         (n_per_shard, 21, 3) face points x, y, visible
    OUT/shard_00000/labels.csv         the generic CSV of docs/ARCHITECTURE.md plus extras

A shard is complete when its ``labels.csv`` exists: the folder is built as ``shard_XXXXX.tmp``,
renamed, and its ``labels.csv`` renamed into place last; an interrupted run resumes by skipping the
complete shards and redoing the others. A worker that cannot start (its assets will not load)
fails the run with one :class:`WorkerStartError` instead of being started again for ever.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from asgpose import crop, geometry
from asgpose.atomic import atomic_path, csv_text, write_text_atomic
from asgpose.datasets.csvfolder import POINTS_NAME
from asgpose.synth import backgrounds, body, lens, occluders, poses, post, scene

#: Bumped when the same (seed, index) would render a different image.
#: 5: the label frame is the canonical face's, fitted per identity (``head_frame``); the chin
#: point is the lowest front point of the chin; identities are biased toward the canonical
#: face's proportions (``makehuman.RECIPES``).
#: 6: the neck, shoulders and upper torso of the base mesh, turned apart from the head by a
#: torso orientation of its own (``body``), in a procedural top (``clothing``); faces with
#: facial hair, recoloured skin tones, freckles, age marks, make-up and hair colours
#: (``appearance``).
#: 7: VERSION 6 with VERSION 3's framing: the crop box from the face points facing the camera
#: (``render.facing_points_2d``), not from those the occlusion test marks.
#: 8: VERSION 7 with headwear on some identities (beanies, caps, headphones: ``headwear``) and
#: light matched to the background on most samples (``scene.match_background``), both from
#: draws of their own.
#: 9: VERSION 8 with cast shadows and ambient occlusion (``shadows``): the same samples,
#: shaded by the light that the head, hair and headwear let through.
#: 10: VERSION 9 through lenses with radial distortion on half the samples (``lens``), from a
#: draw of its own: the other half are VERSION 9's samples.
#: 11: VERSION 9 with the key light's shadow map tested per pixel rather than per vertex
#: (``render_head(shadow_pixels=True)``): the same samples, with sharper shadow edges.
#: 12: VERSION 11 with the shadows of the 2-D occluders (hands, glasses, masks, held objects)
#: on the face under them (``occluders.cast_shadow``), from a draw of its own.
VERSION = "9"
#: Versions this code renders (``HeadSource(version=...)``, ``asgpose synth --engine-version``).
#: Only the MakeHuman heads differ between them: poses, cameras, lights, backgrounds, framing,
#: occluders and effects are drawn alike, and the procedural test head is the same. VERSION 6's
#: torso turn comes from a stream of its own (:func:`body_rng`), so its samples show the same
#: poses and scenes as VERSION 5's.
ENGINE_VERSIONS = ("4", "5", "6", "7", "8", "9", "10", "11", "12")
SPLIT_TAGS = {"train": 0x7A1, "val": 0x7A2, "test": 0x7A3}
IDENTITY_TAG = 0x1D
#: Spawn key of a sample's VERSION 6 body stream (a child of its sample seed).
BODY_TAG = 0xB0D7
#: Spawn key of a sample's VERSION 8 light-matching stream.
LIGHT_TAG = 0x11C8
#: Spawn key of a sample's VERSION 10 lens stream.
LENS_TAG = 0x1E45
#: Spawn key of a sample's VERSION 12 occluder-shadow stream.
OCCLUDER_SHADOW_TAG = 0x05AD
#: Consecutive samples share a head identity: sampling a MakeHuman head costs ~100 ms, a
#: render ~10 ms. 100k images still show 3k different heads (each at 32 random poses, lights...).
SAMPLES_PER_IDENTITY = 32
#: Features of an engine version that a dataset can leave out (``DatasetSpec.without``,
#: ``asgpose synth --without``), for ablations: each draws from a stream of its own, so the
#: rest of every sample stays the version's. ``headwear``: no identity wears any (VERSION 8's
#: beanies, caps and headphones); ``background-light``: the light is not matched to the
#: background (VERSION 8's :func:`asgpose.synth.scene.match_background`).
ABLATIONS = ("headwear", "background-light")
#: Samples per shard folder.
SHARD_SIZE = 1000
#: Samples per multiprocessing task (a multiple of SAMPLES_PER_IDENTITY: cache hits).
CHUNK = 32

CSV_FIELDS = (["image", "pitch", "yaw", "roll"] + [f"r{i}{j}" for i in range(3) for j in range(3)]
              + ["index", "seed", "split", "identity", "framing", "occluder", "look"])


def _split_tag(split: str) -> int:
    if split not in SPLIT_TAGS:
        raise ValueError(f"split must be one of {sorted(SPLIT_TAGS)}, not {split!r}")
    return SPLIT_TAGS[split]


def sample_seed_sequence(seed: int, index: int, split: str = "train") -> np.random.SeedSequence:
    """The seed of sample ``index``: a pure function of ``(split, seed, index)``."""
    return np.random.SeedSequence([_split_tag(split), int(seed), int(index)])


def identity_seed_sequence(seed: int, identity: int, split: str = "train"
                           ) -> np.random.SeedSequence:
    """The seed of head identity ``identity``; disjoint from every sample seed (extra tag)."""
    return np.random.SeedSequence([_split_tag(split), IDENTITY_TAG, int(seed), int(identity)])


def sample_rng(seed: int, index: int, split: str = "train") -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(sample_seed_sequence(seed, index, split)))


def body_rng(seed: int, index: int, split: str = "train") -> np.random.Generator:
    """The generator of sample ``index``'s torso turn (VERSION 6): a child of its sample seed,
    so that the sample's own draws (pose, camera, ...) are those of every version."""
    ss = np.random.SeedSequence([_split_tag(split), int(seed), int(index)], spawn_key=(BODY_TAG,))
    return np.random.Generator(np.random.PCG64(ss))


def light_rng(seed: int, index: int, split: str = "train") -> np.random.Generator:
    """The generator of sample ``index``'s background-matched light (VERSION 8), a child of its
    sample seed like :func:`body_rng`."""
    ss = np.random.SeedSequence([_split_tag(split), int(seed), int(index)], spawn_key=(LIGHT_TAG,))
    return np.random.Generator(np.random.PCG64(ss))


def lens_rng(seed: int, index: int, split: str = "train") -> np.random.Generator:
    """The generator of sample ``index``'s lens distortion (VERSION 10), a child of its sample
    seed like :func:`body_rng`."""
    ss = np.random.SeedSequence([_split_tag(split), int(seed), int(index)], spawn_key=(LENS_TAG,))
    return np.random.Generator(np.random.PCG64(ss))


def occluder_shadow_rng(seed: int, index: int, split: str = "train") -> np.random.Generator:
    """The generator of sample ``index``'s occluder shadow (VERSION 12), a child of its sample
    seed like :func:`body_rng`."""
    ss = np.random.SeedSequence([_split_tag(split), int(seed), int(index)],
                                spawn_key=(OCCLUDER_SHADOW_TAG,))
    return np.random.Generator(np.random.PCG64(ss))


def check_version(version: str) -> str:
    """``version`` as a str, or ValueError when this code cannot render it."""
    version = str(version)
    if version not in ENGINE_VERSIONS:
        raise ValueError(f"engine version must be one of {', '.join(ENGINE_VERSIONS)}, "
                         f"not {version!r}")
    return version


def check_without(without) -> tuple[str, ...]:
    """``without`` (names of :data:`ABLATIONS`) as a sorted tuple, or ValueError."""
    names = tuple(sorted(set(without)))
    bad = [n for n in names if n not in ABLATIONS]
    if bad:
        raise ValueError(f"unknown feature to leave out: {', '.join(bad)} "
                         f"(known: {', '.join(ABLATIONS)})")
    return names


class HeadSource:
    """Head identities by number, with a small per-process LRU cache.

    ``assets``: a MakeHuman assets folder, or None for the renderer's procedural test head.
    ``version``: the engine version whose heads to build (:data:`ENGINE_VERSIONS`).
    """

    def __init__(self, assets: str | Path | None = None, cache_size: int = 8,
                 version: str = VERSION, without: tuple[str, ...] = ()):
        # A str, always: load_assets caches per argument value (a Path would load again).
        self.assets = None if assets is None else str(assets)
        self.version = check_version(version)
        self.without = check_without(without)
        self.cache_size = cache_size
        self._cache: OrderedDict[tuple, object] = OrderedDict()
        self._mh = None

    def _make(self, seed: int, identity: int, split: str):
        ss = identity_seed_sequence(seed, identity, split)
        if self.assets is None:
            from asgpose.synth.mesh import procedural_head

            return procedural_head(int(ss.generate_state(1)[0] % (2 ** 31)))
        from asgpose.synth.makehuman import RECIPES, load_assets

        if self._mh is None:
            self._mh = load_assets(self.assets)
        recipe = RECIPES[self.version]
        if "headwear" in self.without:
            # The headwear is the recipe's last draw: the identity is the same person, bare.
            recipe = replace(recipe, headwear=False)
        return self._mh.sample(np.random.Generator(np.random.PCG64(ss)), recipe=recipe)

    def get(self, seed: int, identity: int, split: str = "train"):
        key = (int(seed), int(identity), split)
        inst = self._cache.get(key)
        if inst is None:
            inst = self._make(seed, identity, split)
            self._cache[key] = inst
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return inst


@dataclass
class Sample:
    """One rendered training crop and its label."""

    image: np.ndarray  #: (S, S, 3) uint8 BGR
    R: np.ndarray  #: (3, 3) label, project convention
    angles: np.ndarray  #: (3,) pitch, yaw, roll degrees; euler_deg_to_matrix(angles) == R
    meta: dict = field(default_factory=dict)
    #: (21, 3) float32 AFLW21-like face points in ``image`` pixels: x, y (exact projections,
    #: hidden or not) and 1 where an annotator would see the point, else 0. None: not known.
    points: np.ndarray | None = None


#: The framing box is never smaller than this fraction of the frontal face-point box: at extreme
#: poses (back of the head, chin up) the few visible points would frame a patch of hair or skin.
MIN_FACE_FRACTION = 0.5
#: ... and never more elongated than this (long side / short side).
MAX_ASPECT = 1.8


#: Engine versions whose crops are framed by the face points facing the camera
#: (:func:`asgpose.synth.render.facing_points_2d`, VERSION 3's rule) rather than by those the
#: occlusion test marks; VERSION 7 is VERSION 6 with this framing.
FACING_FRAMING = ("7", "8", "9", "10", "11", "12")
#: Engine versions that match the light to the background (:func:`scene.match_background`).
BACKGROUND_LIGHT = ("8", "9", "10", "11", "12")
#: Engine versions whose lights cast shadows and whose ambient is occluded
#: (:mod:`asgpose.synth.shadows`). No draws of their own: a VERSION 9 sample is VERSION 8's.
SHADOWED = ("9", "10", "11", "12")
#: Shadowed versions that test the key light's shadow map per pixel (the others per vertex).
PIXEL_SHADOWS = ("11", "12")
#: Versions whose 2-D occluders cast the key light's shadow on the face.
OCCLUDER_SHADOWS = ("12",)
#: Versions whose cameras may have radial lens distortion (:mod:`asgpose.synth.lens`).
DISTORTED_LENS = ("10",)


def _framing_points(pts: np.ndarray, inst, cam, t: np.ndarray) -> np.ndarray:
    """Visible face points, or the corners of a minimum-size box around them (see above)."""
    head = inst.vertices[inst.face_points].astype(np.float64)
    frontal = cam.fx * float(max(np.ptp(head[:, 0]), np.ptp(head[:, 1]))) / max(float(t[2]), 1e-6)
    ok = np.isfinite(pts).all(axis=1)
    if ok.sum() >= 3:
        b = np.r_[pts[ok].min(0), pts[ok].max(0)]
        centre = 0.5 * (b[:2] + b[2:])
    else:
        b, centre = None, cam.project(t)
    if b is None:
        hw = hh = 0.5 * MIN_FACE_FRACTION * frontal
    else:
        w, h = b[2] - b[0], b[3] - b[1]
        # A few points on a line (an ear and the jaw) would stretch the crop 3:1.
        lo = max(MIN_FACE_FRACTION * frontal, max(w, h)) / MAX_ASPECT
        if max(w, h) >= MIN_FACE_FRACTION * frontal and min(w, h) >= lo:
            return pts
        hw = 0.5 * max(w, lo, MIN_FACE_FRACTION * frontal if w >= h else 0.0)
        hh = 0.5 * max(h, lo, MIN_FACE_FRACTION * frontal if h > w else 0.0)
    return np.array([[centre[0] - hw, centre[1] - hh], [centre[0] + hw, centre[1] + hh]])


def _black_outside_frame(img: np.ndarray, box: np.ndarray, cam) -> np.ndarray:
    """Black where the crop reaches past the camera frame, as ``crop.crop`` pads a real frame."""
    size = img.shape[0]
    A = crop.crop_affine(box, size)
    j = np.arange(size, dtype=np.float64)
    # Frame pixel of each crop pixel centre; inside when within the frame's pixel borders.
    fx, fy = (j - A[0, 2]) / A[0, 0], (j - A[1, 2]) / A[1, 1]
    in_x = (fx >= -0.5) & (fx <= cam.width - 0.5)
    in_y = (fy >= -0.5) & (fy <= cam.height - 0.5)
    if in_x.all() and in_y.all():
        return img
    return img * (in_y[:, None] & in_x[None, :])[..., None].astype(img.dtype)


def _eye_centres(points: np.ndarray) -> tuple[np.ndarray, float]:
    from asgpose.synth.mesh import AFLW21_NAMES

    idx = [AFLW21_NAMES.index("right_eye_center"), AFLW21_NAMES.index("left_eye_center")]
    eyes = points[idx]
    p = points[np.isfinite(points).all(axis=1)]
    size = float(np.ptp(p[:, 0])) if len(p) >= 2 else 0.0
    return eyes, 0.035 * size


def render_sample(index: int, seed: int, size: int = 128, split: str = "train",
                  heads: HeadSource | None = None, detector_p: float = 0.5,
                  occluder_p: float = 0.3, effects: bool = True,
                  pose_prior: str = poses.DEFAULT_POSE_PRIOR) -> Sample:
    """Render sample ``index`` of the dataset ``(seed, split)`` as an ``size`` x ``size`` crop.

    Pose from :func:`asgpose.synth.poses.sample_pose` (used as the apparent pose, i.e. the label
    the crop shows), identity ``index // SAMPLES_PER_IDENTITY`` from ``heads`` (procedural head
    when None), camera, lights, background, framing, occluder and image effects from
    :mod:`asgpose.synth.scene`, :mod:`~asgpose.synth.backgrounds`, :mod:`~asgpose.synth.occluders`
    and :mod:`~asgpose.synth.post`. ``pose_prior``: the name of the still-pose prior
    (:data:`asgpose.synth.poses.POSE_PRIORS`).
    """
    from asgpose.synth.render import face_points_2d, facing_points_2d, place_head, render_head

    heads = HeadSource() if heads is None else heads
    rng = sample_rng(seed, index, split)
    identity = int(index) // SAMPLES_PER_IDENTITY
    inst = heads.get(seed, identity, split)

    angles = poses.sample_pose(rng, poses.pose_prior(pose_prior))
    R = geometry.euler_deg_to_matrix(angles)
    cam, t = scene.sample_camera(rng)
    Q, t = place_head(inst, R, cam, t, pose_frame="apparent")
    torso = None
    if getattr(inst, "neck_weight", None) is not None:  # VERSION 6: the torso turns apart
        torso = body.torso_orientation(Q, body.sample_torso_turn(body_rng(seed, index, split)))
    marked = face_points_2d(inst, Q, t, cam, torso)
    # The occlusion test's points still place the occluders and the eyes' effects.
    framer = facing_points_2d(inst, Q, t, cam) if heads.version in FACING_FRAMING else marked
    framing_pts = _framing_points(framer, inst, cam, t)
    distortion = None
    if heads.version in DISTORTED_LENS:
        distortion = lens.sample_distortion(lens_rng(seed, index, split), cam)
    if distortion is not None:  # frame the face where the distorted lens shows it
        framing_pts = lens.distort_points(framing_pts, cam, distortion)
    box, framing, _ = scene.sample_crop_box(framing_pts, rng, detector_p=detector_p)
    light = scene.sample_lighting(rng)
    bg = backgrounds.random_background(rng, size, size)
    if heads.version in BACKGROUND_LIGHT and "background-light" not in heads.without:
        light = scene.match_background(light, bg, light_rng(seed, index, split))
    lighting = light.to_lighting()
    if distortion is None:
        res = render_head(inst, R, cam, lighting, size=size, background=bg, t=t, crop_box=box,
                          pose_frame="apparent", face_points=marked, body=torso,
                          shadows=heads.version in SHADOWED,
                          shadow_pixels=heads.version in PIXEL_SHADOWS)
    else:
        warp = lens.crop_warp(box, size, cam, distortion)
        pinhole = render_head(inst, R, cam, lighting, size=warp.source_size, t=t,
                              crop_box=warp.source_box, pose_frame="apparent",
                              face_points=marked, body=torso, shadows=heads.version in SHADOWED,
                              shadow_pixels=heads.version in PIXEL_SHADOWS)
        res = lens.warp_render(pinhole, warp, cam, distortion, bg)
    img = _black_outside_frame(res.image, box, cam)
    occ = ""
    if occluder_p > 0:
        tex = backgrounds.random_background(rng, size, size) if rng.random() < 0.5 else None
        foot = np.zeros(img.shape[:2], np.uint8) if heads.version in OCCLUDER_SHADOWS else None
        occ = occluders.random_occluder(img, res.face_points_2d, rng, p=occluder_p, texture=tex,
                                        mask=foot)
        if occ and foot is not None and len(lighting.directions):
            gap = occluder_shadow_rng(seed, index, split).uniform(*occluders.SHADOW_GAP_M[occ])
            img = occluders.cast_shadow(
                img, foot / 255.0, res.alpha, lighting.directions[0],
                res.camera.fx / float(res.t[2]), gap,
                occluders.key_light_share(lighting.ambient, lighting.colors))
    info: dict = {"look": "color"}
    if effects:
        eyes, radius = _eye_centres(res.face_points_2d)
        img, info = post.random_effects(img, rng, mask=res.mask, eyes=eyes, eye_radius=radius)
    meta = {"index": int(index), "seed": int(seed), "split": split, "identity": identity,
            "framing": framing, "occluder": occ, "look": info.get("look", "color"),
            "head": getattr(inst, "name", "")}
    return Sample(image=np.ascontiguousarray(img), R=res.R, angles=np.asarray(angles), meta=meta,
                  points=face_point_labels(res.face_points_all_2d, res.face_points_2d))


def face_point_labels(all_2d: np.ndarray, marked_2d: np.ndarray) -> np.ndarray:
    """``(K, 3)`` float32 rows ``(x, y, visible)``: the exact projections ``all_2d`` ``(K, 2)``
    and 1 where the annotator's points ``marked_2d`` ``(K, 2)`` (NaN when hidden) have one."""
    vis = np.isfinite(marked_2d).all(axis=1)
    return np.concatenate([all_2d, vis[:, None]], axis=1).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Sharded dataset on disk.

def assets_fingerprint(assets: str | Path | None) -> str:
    """sha256 over the relative paths and sizes of the asset files ("procedural" when None).

    Sizes, not contents: hashing 64 MB of PNGs on every run would cost more than it protects.
    """
    if assets is None:
        return "procedural"
    root = Path(assets)
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(f"{p.relative_to(root).as_posix()}\0{p.stat().st_size}\n".encode())
    return h.hexdigest()


def shard_name(k: int) -> str:
    return f"shard_{k:05d}"


def image_name(index: int) -> str:
    return f"{index:09d}.jpg"


def label_row(sample: Sample) -> dict:
    """The CSV row of a sample (image path relative to the shard's labels.csv)."""
    m = sample.meta
    row = {"image": image_name(m["index"])}
    for k, v in zip(("pitch", "yaw", "roll"), sample.angles, strict=True):
        row[k] = f"{float(v):.6f}"
    for i in range(3):
        for j in range(3):
            row[f"r{i}{j}"] = f"{float(sample.R[i, j]):.9f}"
    for k in ("index", "seed", "split", "identity", "framing", "occluder", "look"):
        row[k] = m[k]
    return row


def _json_text(obj: dict) -> str:
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


# Per-process state of the pool workers.
_WORKER: dict = {}


class WorkerStartError(RuntimeError):
    """A rendering worker could not start (its assets would not load, say)."""


def _init_worker(assets: str | None, threads: int = 1, version: str = VERSION,
                 without: tuple[str, ...] = ()) -> None:
    cv2.setNumThreads(threads)
    try:
        _WORKER["heads"] = HeadSource(assets, version=version, without=without)
        if assets is not None:
            from asgpose.synth.makehuman import load_assets

            load_assets(str(assets))
    except Exception as e:  # noqa: BLE001 - kept whole, raised again by the first task
        # A pool whose initializer raises prints a traceback and starts a new worker, which
        # fails the same way, for ever: the run would hang. The first task raises it instead,
        # and the parent gets one error.
        _WORKER["start_error"] = WorkerStartError(
            f"a rendering worker could not start: {type(e).__name__}: "
            f"{' '.join(str(e).split())}")


#: The shard file of the rows' face points (:class:`Sample`'s ``points``), ``(n, 21, 3)``
#: float32 in row order; a sidecar, so labels.csv stays the generic CSV.
POINTS_FILE = POINTS_NAME
POINTS_KEY = "_points"


def _render_chunk(task: tuple) -> list[dict]:
    """Render indices [start, stop) into the shard's temporary folder. -> CSV rows."""
    start, stop, seed, split, size, tmp_dir, quality, prior = task
    if "start_error" in _WORKER:
        raise _WORKER["start_error"]
    heads = _WORKER.get("heads") or HeadSource(None)
    rows = []
    for i in range(start, stop):
        s = render_sample(i, seed, size, split, heads=heads, pose_prior=prior)
        ok, buf = cv2.imencode(".jpg", s.image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError(f"could not encode sample {i}")
        (Path(tmp_dir) / image_name(i)).write_bytes(buf.tobytes())
        # The face points travel with the row to the shard's points.npy, not into the CSV.
        rows.append({**label_row(s), POINTS_KEY: s.points})
    return rows


@dataclass
class DatasetSpec:
    n: int
    seed: int
    size: int
    split: str = "train"
    shard_size: int = SHARD_SIZE
    jpeg_quality: int = 95
    assets: str | None = None
    version: str = VERSION  #: engine version (ENGINE_VERSIONS)
    pose_prior: str = poses.DEFAULT_POSE_PRIOR  #: still-pose prior (poses.POSE_PRIORS)
    #: features of ``version`` left out (:data:`ABLATIONS`)
    without: tuple[str, ...] = ()

    def manifest(self) -> dict:
        n_shards = (self.n + self.shard_size - 1) // self.shard_size
        man = {"n": self.n, "seed": self.seed, "size": self.size, "split": self.split,
               "shard_size": self.shard_size, "jpeg_quality": self.jpeg_quality,
               "version": check_version(self.version),
               "assets_hash": assets_fingerprint(self.assets),
               "shards": [shard_name(k) for k in range(n_shards)],
               "format": "csv", "labels": "shard_XXXXX/labels.csv"}
        if self.version != "4":
            # An earlier, reverted VERSION 5 (a farther camera, EXPERIMENTS.md "The v5 run")
            # wrote manifests without this key: resuming one of those folders must fail.
            man["head_frame"] = "canonical"
        poses.pose_prior(self.pose_prior)  # a one-line error for an unknown name
        if self.pose_prior != poses.DEFAULT_POSE_PRIOR:
            # Only when not the default: the manifests of every earlier folder stay valid.
            man["pose_prior"] = self.pose_prior
        if check_without(self.without):  # likewise only when some feature is left out
            man["without"] = list(check_without(self.without))
        return man


class ManifestMismatch(ValueError):
    """The output folder holds a dataset made with other parameters."""


def write_dataset(out: str | Path, spec: DatasetSpec, workers: int = 1,
                  progress: Callable[[int], None] | None = None) -> dict:
    """Render the dataset ``spec`` into ``out`` (resumable; see the module docstring).

    ``progress(k)`` is called with the number of samples finished (including skipped shards).
    Returns the manifest. Raises :class:`ManifestMismatch` when ``out`` holds another dataset.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    man = spec.manifest()
    mpath = out / "manifest.json"
    if mpath.exists():
        old = json.loads(mpath.read_text())
        old.pop("complete", None)
        if old != man:
            diff = sorted(k for k in set(man) | set(old) if man.get(k) != old.get(k))
            raise ManifestMismatch(f"{out} holds a different synthetic dataset "
                                   f"(differs in: {', '.join(diff)}); use another --out")
    write_text_atomic(mpath, _json_text({**man, "complete": False}))

    todo: dict[int, list[tuple]] = {}
    for k in range(len(man["shards"])):
        lo, hi = k * spec.shard_size, min((k + 1) * spec.shard_size, spec.n)
        final = out / shard_name(k)
        if (final / "labels.csv").exists():
            if progress:
                progress(hi - lo)
            continue
        tmp = out / (shard_name(k) + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(final, ignore_errors=True)
        tmp.mkdir()
        todo[k] = [(a, min(a + CHUNK, hi), spec.seed, spec.split, spec.size, str(tmp),
                    spec.jpeg_quality, spec.pose_prior) for a in range(lo, hi, CHUNK)]

    tasks = [(k, t) for k, ts in todo.items() for t in ts]
    pending = {k: len(ts) for k, ts in todo.items()}
    rows: dict[int, list[dict]] = {k: [] for k in todo}

    def finish(k: int, r: list[dict]) -> None:
        rows[k].extend(r)
        pending[k] -= 1
        if progress:
            progress(len(r))
        if pending[k] == 0:
            tmp = out / (shard_name(k) + ".tmp")
            shard_rows = sorted(rows.pop(k), key=lambda x: int(x["index"]))
            points = np.stack([r.pop(POINTS_KEY) for r in shard_rows])
            with atomic_path(tmp / POINTS_FILE) as part, open(part, "wb") as f:
                np.save(f, points)
            # labels.csv appears last, after the folder got its final name: a shard folder
            # with labels.csv is complete, whatever moment a crash happened at.
            write_text_atomic(tmp / "labels.csv.part", csv_text(shard_rows, CSV_FIELDS))
            final = out / shard_name(k)
            os.replace(tmp, final)
            os.replace(final / "labels.csv.part", final / "labels.csv")

    if workers <= 1 or len(tasks) <= 1:
        _init_worker(spec.assets, threads=max(cv2.getNumThreads(), 1), version=spec.version,
                     without=check_without(spec.without))
        for k, t in tasks:
            finish(k, _render_chunk(t))
    else:
        import multiprocessing as mp

        # "spawn", not "fork": a fork after OpenCV or numba started their thread pools can
        # deadlock the children. Each worker loads the assets once (about a second); the
        # renderer's numba kernels come from numba's on-disk cache.
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker,
                      initargs=(spec.assets, 1, spec.version,
                                check_without(spec.without))) as pool:
            it = pool.imap_unordered(_tagged_chunk, tasks)
            for k, r in it:
                finish(k, r)
    man["complete"] = True
    write_text_atomic(mpath, _json_text(man))
    return man


def _tagged_chunk(kt: tuple) -> tuple[int, list[dict]]:
    k, t = kt
    return k, _render_chunk(t)


def iter_dataset_rows(root: str | Path) -> Iterator[tuple[Path, dict]]:
    """``(csv_folder, row)`` for every row of every shard of a written dataset."""
    root = Path(root)
    for d in sorted(root.glob("shard_*")):
        if d.suffix == ".tmp" or not (d / "labels.csv").exists():
            continue
        with open(d / "labels.csv", newline="") as f:
            for row in csv.DictReader(f):
                yield d, row


def row_matrix(row: dict) -> np.ndarray:
    """``(3, 3)`` label of a CSV row."""
    return np.array([[float(row[f"r{i}{j}"]) for j in range(3)] for i in range(3)])

