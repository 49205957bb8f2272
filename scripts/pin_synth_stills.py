"""Print (or write) the fingerprints that ``tests/test_synth_versions.py`` holds renders to.

A fingerprint is what a still must keep across machines: its label and an 8x8 grid of block
means per channel. Bytes are not kept: the same code renders a few pixels differently on
another CPU (issue 22's CI: ``train/0/0/64`` changed its bytes on a new machine, in every
engine version, while 15 other stills did not), so byte hashes pinned the machine, not the
engine.

    python scripts/pin_synth_stills.py --assets ../shared/assets/makehuman \
        --out tests/data/synth_stills.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

#: The stills every engine version is pinned by: (split, seed, index, size).
STILLS = (("train", 0, 0, 64), ("train", 0, 5, 64), ("train", 0, 40, 64), ("val", 3, 7, 96))
GRID = 8


def thumbnail(image: np.ndarray, grid: int = GRID) -> np.ndarray:
    """Block means of an (H, W, C) uint8 image on a ``grid`` x ``grid`` grid: (grid, grid, C)
    float64. H and W must be multiples of ``grid``."""
    h, w, c = image.shape
    if h % grid or w % grid:
        raise ValueError(f"image {h}x{w} is not a multiple of the {grid}x{grid} grid")
    return image.reshape(grid, h // grid, grid, w // grid, c).astype(np.float64).mean((1, 3))


def thumbnail_hex(image: np.ndarray) -> str:
    """:func:`thumbnail` rounded to uint8, as hex (row-major, channels last)."""
    return np.clip(np.rint(thumbnail(image)), 0, 255).astype(np.uint8).tobytes().hex()


def parse_thumbnail(text: str, channels: int = 3, grid: int = GRID) -> np.ndarray:
    """Inverse of :func:`thumbnail_hex`: (grid, grid, channels) float64."""
    flat = np.frombuffer(bytes.fromhex(text), np.uint8)
    return flat.reshape(grid, grid, channels).astype(np.float64)


def still_key(split: str, seed: int, index: int, size: int) -> str:
    return f"{split}/{seed}/{index}/{size}"


def fingerprints(assets: str, versions: tuple[str, ...]) -> dict:
    import cv2

    from asgpose.synth.engine import HeadSource, render_sample

    cv2.setNumThreads(1)
    out: dict = {}
    for version in versions:
        heads = HeadSource(assets, version=version)
        out[version] = {}
        for split, seed, index, size in STILLS:
            s = render_sample(index, seed, size, split, heads=heads)
            out[version][still_key(split, seed, index, size)] = {
                "thumbnail": thumbnail_hex(s.image),
                "R": [round(float(v), 12) for v in s.R.ravel()],
            }
    return out


def main(argv: list[str] | None = None) -> int:
    from asgpose.synth.engine import ENGINE_VERSIONS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", required=True, help="the MakeHuman asset folder")
    ap.add_argument("--versions", nargs="+", default=list(ENGINE_VERSIONS))
    ap.add_argument("--out", type=Path, help="write JSON here (atomically); default: stdout")
    args = ap.parse_args(argv)
    if not Path(args.assets).is_dir():
        print(f"error: no asset folder at {args.assets}", file=sys.stderr)
        return 2
    prints = fingerprints(args.assets, tuple(args.versions))
    text = json.dumps(prints, indent=1, sort_keys=True) + "\n"
    if args.out is None:
        sys.stdout.write(text)
        return 0
    fd, tmp = tempfile.mkstemp(dir=args.out.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
