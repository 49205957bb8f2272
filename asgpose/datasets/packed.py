"""Training images packed once into one uint8 array on disk, read by memory map.

The per-sample path decodes a JPEG, crops and augments every sample in Python worker
processes that compete with the training threads for the same two cores. The renders of
``asgpose synth`` are already crops (no protocol box) of one size, so they are decoded once
into ``images.u8`` (``N x H x W x 3`` uint8 BGR, raw, C order) and a batch is a gather of rows:
the page cache serves them, and the augmentation runs per batch in torch
(:mod:`asgpose.datasets.batch_augment`). 300,000 crops at 128 px take 14.7 GB of disk.

A pack folder::

    PACK/images.u8      the crops, in record order
    PACK/labels.npy     (N, 3, 3) float32 rotations
    PACK/points.npy     (N, K, 3) float32 face points (x, y, visible), when every record has them
    PACK/meta.json      n, height, width, version and the records' fingerprint; written last

A pack whose fingerprint differs from the records it is asked for is rebuilt; an interrupted
pack leaves no ``meta.json`` and is rebuilt too. Torch-free.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asgpose.atomic import atomic_path, write_text_atomic
from asgpose.datasets.records import PoseRecord, load_image

PACK_VERSION = 1
IMAGES, LABELS, POINTS, META = "images.u8", "labels.npy", "points.npy", "meta.json"


class NotPackable(ValueError):
    """The records cannot be packed (a protocol box, mixed sizes, no full rotation)."""


def fingerprint(records: Sequence[PoseRecord]) -> str:
    """sha256 over the records' image paths, file sizes and rotations: any change to what a
    pack would hold changes it."""
    h = hashlib.sha256()
    for r in records:
        try:
            size = os.stat(r.image).st_size
        except OSError:
            size = -1
        h.update(f"{Path(r.image).as_posix()}\0{r.index}\0{size}\n".encode())
        h.update(np.asarray(r.R, np.float32).tobytes() if r.R is not None else b"none")
        if r.points is not None:  # absent points hash as before: old packs stay current
            h.update(np.asarray(r.points, np.float32).tobytes())
    return h.hexdigest()


def check_packable(records: Sequence[PoseRecord]) -> tuple[int, int]:
    """``(height, width)`` shared by every record, or :class:`NotPackable` saying why."""
    if not records:
        raise NotPackable("no records")
    if any(r.box is not None for r in records):
        raise NotPackable("records with a protocol box (only whole-image crops, e.g. renders, "
                          "are packed)")
    if any(r.R is None for r in records):
        raise NotPackable("records without a full rotation")
    h, w = load_image(records[0]).shape[:2]
    return int(h), int(w)


@dataclass(frozen=True)
class PackedImages:
    """An opened pack. ``images``: read-only ``(N, H, W, 3)`` uint8 memmap; ``labels``:
    ``(N, 3, 3)`` float32; ``points``: ``(N, K, 3)`` float32 face points, or None."""

    root: Path
    images: np.ndarray
    labels: np.ndarray
    points: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def gather(self, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(B, H, W, 3)`` uint8 crops and ``(B, 3, 3)`` labels of ``indices``, in order."""
        idx = np.asarray(indices, dtype=np.int64)
        # Rows are read in ascending order (sequential-ish on disk), then put back in order.
        order = np.argsort(idx, kind="stable")
        out = np.empty((len(idx), *self.images.shape[1:]), np.uint8)
        out[order] = self.images[idx[order]]
        return out, self.labels[idx]

    def gather_points(self, indices: Sequence[int]) -> np.ndarray:
        """``(B, K, 3)`` face points of ``indices``; ValueError when the pack has none."""
        if self.points is None:
            raise ValueError(f"the pack {self.root} holds no face points (its records had none)")
        return self.points[np.asarray(indices, dtype=np.int64)]


def open_pack(root: str | Path) -> PackedImages:
    root = Path(root)
    meta = json.loads((root / META).read_text())
    shape = (int(meta["n"]), int(meta["height"]), int(meta["width"]), 3)
    images = np.memmap(root / IMAGES, dtype=np.uint8, mode="r", shape=shape)
    labels = np.load(root / LABELS)
    points = np.load(root / POINTS) if meta.get("points") else None
    return PackedImages(root, images, labels, points)


def pack_is_current(root: str | Path, fp: str) -> bool:
    try:
        meta = json.loads((Path(root) / META).read_text())
    except (OSError, ValueError):
        return False
    return meta.get("version") == PACK_VERSION and meta.get("fingerprint") == fp


def pack_records(records: Sequence[PoseRecord], root: str | Path, threads: int = 2,
                 progress: Callable[[int], None] | None = None) -> PackedImages:
    """Decode ``records`` into the pack at ``root`` (reused when already current).

    ``threads``: decoding threads (OpenCV releases the GIL while it decodes). ``progress(k)``
    is called with the number of images decoded since the last call.
    """
    root = Path(root)
    fp = fingerprint(records)
    if pack_is_current(root, fp):
        return open_pack(root)
    h, w = check_packable(records)
    root.mkdir(parents=True, exist_ok=True)
    (root / META).unlink(missing_ok=True)
    n = len(records)
    with atomic_path(root / IMAGES) as tmp:
        # A raw file, not .npy: np.memmap maps it with a known shape and no header parsing.
        images = np.memmap(tmp, dtype=np.uint8, mode="w+", shape=(n, h, w, 3))

        def decode(i: int) -> None:
            img = load_image(records[i])
            if img.shape[:2] != (h, w):
                raise NotPackable(f"{records[i].image}: {img.shape[1]}x{img.shape[0]}, the "
                                  f"others are {w}x{h}")
            images[i] = img

        chunk = 256
        with ThreadPoolExecutor(max(1, threads)) as pool:
            for lo in range(0, n, chunk):
                hi = min(lo + chunk, n)
                list(pool.map(decode, range(lo, hi)))
                if progress:
                    progress(hi - lo)
        images.flush()
    labels = np.stack([np.asarray(r.R, np.float32) for r in records])
    with atomic_path(root / LABELS) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, labels)
    has_points = all(r.points is not None for r in records)
    (root / POINTS).unlink(missing_ok=True)
    if has_points:
        try:
            points = np.stack([np.asarray(r.points, np.float32) for r in records])
        except ValueError:
            raise NotPackable("records with different numbers of face points") from None
        with atomic_path(root / POINTS) as tmp, open(tmp, "wb") as f:
            np.save(f, points)
    # meta.json last: a pack with it is complete.
    write_text_atomic(root / META, json.dumps({
        "version": PACK_VERSION, "n": n, "height": h, "width": w, "fingerprint": fp,
        "points": has_points}) + "\n")
    return open_pack(root)
