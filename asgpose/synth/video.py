"""Synthetic videos with per-frame ground truth, for end-to-end tests of the runtime.

One or two rendered people move their heads along smooth trajectories
(:func:`asgpose.synth.poses.trajectory`: turns, nods, tilts, looking down at a phone, mirror
checks) in front of a fixed photo background. Writes an mp4v video (what pip OpenCV can write)
and a CSV in the app's schema (:data:`GT_FIELDS`), one row per face per frame, ordered by frame
then ``face_id``:

* ``x, y, w, h``: the box of the visible face points (AFLW-21-like: brows to chin, ear to ear),
  the framing a face detector reports;
* ``yaw, pitch, roll`` degrees and ``r00..r22``: the label of the face (its apparent pose, what a
  crop around it shows), project convention (``asgpose.geometry``);
* ``det_score`` and ``confidence``: 1.0 (ground truth).
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from asgpose import geometry
from asgpose.atomic import TempSibling, csv_text, write_text_atomic
from asgpose.crop import clip_box
from asgpose.synth import backgrounds, poses, scene

if TYPE_CHECKING:  # for annotations only: the renderer (numba) is imported when a frame is drawn
    from asgpose.synth.render import Lighting

GT_FIELDS = (["frame", "time_s", "face_id", "x", "y", "w", "h", "det_score", "yaw", "pitch",
              "roll"] + [f"r{i}{j}" for i in range(3) for j in range(3)] + ["confidence"])
#: Seed tag of videos: disjoint from the training and validation seeds of ``engine``.
VIDEO_TAG = 0x51D


@dataclass
class Person:
    head: object
    angles: np.ndarray  # (T, 3) pitch, yaw, roll degrees (camera-frame pose)
    centre: np.ndarray  # (T, 3) head centre, metres, camera frame


def _people(n: int, seconds: float, fps: float, rng: np.random.Generator, heads: list,
            wh: tuple[int, int], fov: float) -> list[Person]:
    out = []
    w, h = wh
    half_w = np.tan(np.deg2rad(fov) / 2)
    for k in range(n):
        dist = rng.uniform(0.55, 0.75) if n == 1 else rng.uniform(0.75, 0.95)
        # Two people: one on each side of the frame; one person: near the middle.
        x = rng.uniform(-0.05, 0.05) if n == 1 else (-1) ** (k + 1) * rng.uniform(0.4, 0.5)
        x *= half_w * dist
        y = rng.uniform(-0.05, 0.1) * half_w * dist * h / w
        drift = poses.position_track(seconds, fps, rng, amp=0.03)
        T = len(drift)
        c = np.empty((T, 3))
        c[:, 0] = x + drift[:, 0] * dist
        c[:, 1] = y + drift[:, 1] * dist
        c[:, 2] = dist + 0.04 * np.sin(np.linspace(0, rng.uniform(1, 3), T) + rng.uniform(0, 6))
        start = np.array([rng.uniform(-5, 5), -x / abs(x) * 15 if n > 1 else 0.0, 0.0])
        out.append(Person(heads[k], poses.trajectory(seconds, fps, rng, start=start), c))
    return out


def _row(frame: int, fps: float, face_id: int, box: np.ndarray, R: np.ndarray) -> dict:
    pitch, yaw, roll = geometry.matrix_to_euler_deg(R)
    x0, y0, x1, y1 = box
    row = {"frame": frame, "time_s": f"{frame / fps:.4f}", "face_id": face_id,
           "x": f"{x0:.2f}", "y": f"{y0:.2f}", "w": f"{x1 - x0:.2f}", "h": f"{y1 - y0:.2f}",
           "det_score": "1.0", "yaw": f"{yaw:.4f}", "pitch": f"{pitch:.4f}", "roll": f"{roll:.4f}"}
    for i in range(3):
        for j in range(3):
            row[f"r{i}{j}"] = f"{R[i, j]:.7f}"
    row["confidence"] = "1.0"
    return row


@dataclass
class VideoPlan:
    """Everything random about a clip except the head identities (cheap to draw)."""

    camera: object
    people: list[Person]
    background: np.ndarray  # (H, W, 3) uint8
    lighting: scene.LightingParams
    rng: np.random.Generator  # continues into the per-frame sensor noise


def plan_video(seconds: float, fps: float, size: tuple[int, int], people: int, seed: int,
               heads: list | None = None) -> VideoPlan:
    """Draw camera, trajectories, background and lights of clip ``seed``."""
    from asgpose.synth.camera import perspective_camera

    if people not in (1, 2):
        raise ValueError(f"--people must be 1 or 2, not {people}")
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([VIDEO_TAG, int(seed)])))
    w, h = size
    fov = float(rng.uniform(55, 70))
    cam = perspective_camera(w, h, fov)
    heads = [None] * people if heads is None else heads
    persons = _people(people, seconds, fps, rng, heads, (w, h), fov)
    photos = backgrounds.load_photos(backgrounds.SCENE_PHOTOS)
    bg = backgrounds.photo_background(rng, h, w, photos=photos or None)
    bg = cv2.GaussianBlur(bg, (0, 0), 1.2)  # a real lens is rarely focused on the wall
    light = scene.sample_lighting(rng)
    # Videos are lit for people: a key light in front, no coloured extremes, no darkness.
    light = scene.LightingParams(ambient=np.clip(light.ambient, 0.3, 0.5),
                                 directions=light.directions,
                                 colors=np.clip(light.colors, 0.4, 0.9), specular=light.specular)
    return VideoPlan(cam, persons, bg, light, rng)


def _render_frame(plan: VideoPlan, f: int, lighting: Lighting, noise: float,
                  shadows: bool = False, shadow_pixels: bool = False
                  ) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Frame ``f`` of the clip and each person's (face box, label); the sensor noise continues
    ``plan.rng``, so frames must be drawn in order. ``shadows``, ``shadow_pixels``: as
    :func:`~asgpose.synth.render.render_head`'s (engine VERSIONS 9 and 11)."""
    from asgpose.synth.render import render_head

    frame = plan.background
    h, w = frame.shape[:2]
    # Farthest first, so the nearer person is drawn over.
    order = sorted(range(len(plan.people)), key=lambda k: -plan.people[k].centre[f, 2])
    labels = {}
    for k in order:
        p = plan.people[k]
        R = geometry.euler_deg_to_matrix(p.angles[f])
        res = render_head(p.head, R, plan.camera, lighting, background=frame, t=p.centre[f],
                          pose_frame="camera", shadows=shadows, shadow_pixels=shadow_pixels)
        frame = res.image
        labels[k] = (clip_box(res.face_box, (w, h)), res.R)
    if noise > 0:
        n = plan.rng.normal(0, noise, frame.shape).astype(np.float32)
        frame = np.clip(frame.astype(np.float32) + n, 0, 255).astype(np.uint8)
    return frame, labels


def make_video(out: str | Path, seconds: float = 6.0, fps: float = 10.0,
               size: tuple[int, int] = (640, 480), people: int = 1, seed: int = 0,
               assets: str | Path | None = None, gt_csv: str | Path | None = None,
               noise: float = 2.0, progress: Callable[[int], None] | None = None,
               engine_version: str | None = None) -> Path:
    """Render the clip to ``out`` (mp4v) and its ground truth to ``gt_csv`` (default: .csv next).

    Both files are written atomically. Returns the CSV path. ``engine_version``: whose heads
    (and so whose label frame) to render (``engine.ENGINE_VERSIONS``; default the current),
    and whether they are shadowed (VERSION 9 on: ``engine.SHADOWED``; the labels are the same).
    """
    from asgpose.synth.engine import PIXEL_SHADOWS, SHADOWED, VERSION, HeadSource

    if people not in (1, 2):
        raise ValueError(f"--people must be 1 or 2, not {people}")
    out = Path(out)
    gt = out.with_suffix(".csv") if gt_csv is None else Path(gt_csv)
    src = HeadSource(assets, version=VERSION if engine_version is None else engine_version)
    # Identities from the "test" seed space (never the training or validation identities).
    heads = [src.get(seed, VIDEO_TAG * 16 + k, "test") for k in range(people)]
    plan = plan_video(seconds, fps, size, people, seed, heads)
    w, h = size
    lighting = plan.lighting.to_lighting()

    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    # The temporary keeps the video's extension: cv2.VideoWriter picks the container by it.
    with TempSibling(out, suffix=out.suffix) as staged:
        staged.close_fd()  # the writer opens the file by name
        writer = cv2.VideoWriter(str(staged.tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                 (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write mp4v video to {staged.tmp}")
        try:
            for f in range(len(plan.people[0].angles)):
                frame, labels = _render_frame(plan, f, lighting, noise,
                                              shadows=src.version in SHADOWED,
                                              shadow_pixels=src.version in PIXEL_SHADOWS)
                writer.write(frame)
                rows += [_row(f, fps, k, *labels[k]) for k in range(people)]
                if progress:
                    progress(1)
        finally:
            writer.release()  # before the commit or discard: the container is finished here
    write_text_atomic(gt, csv_text(rows, GT_FIELDS))
    return gt


def read_ground_truth(path: str | Path) -> list[dict]:
    """Rows of a ground-truth CSV, numbers as floats (``frame``, ``face_id`` as ints)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            d = {k: float(v) for k, v in r.items()}
            d["frame"], d["face_id"] = int(d["frame"]), int(d["face_id"])
            rows.append(d)
    return rows
