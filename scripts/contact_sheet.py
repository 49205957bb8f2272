"""Contact sheet of synthetic renders: two or more engine versions, pose for pose.

    python scripts/contact_sheet.py --assets ../shared/assets/makehuman \
        --out docs/images/contact_sheet_v6.png                  # VERSION 5 against 6
    python scripts/contact_sheet.py --versions 6,7 --out docs/images/contact_sheet_v7.png
    python scripts/contact_sheet.py --real ../shared/data/aflw-yaw-val --out /tmp/sheet_real.png

Each column is one sample ``(seed, index)`` rendered by every version (every version draws the
same pose, camera, light and background for a sample), 128 px crops as the trainer sees them;
the columns are picked to span yaw from one profile to the other, one identity each.

``--real DIR`` adds a row of real crops (an ``aflw-yaw`` folder) of the nearest yaws, for one's
own eyes only: research-only photos must never be committed or published, so the sheet is then
refused inside the repository.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np

from asgpose.synth import engine, poses

REPO = Path(__file__).resolve().parents[1]


def pick_samples(n: int, seed: int, split: str = "val") -> list[int]:
    """``n`` sample indices, one identity each, whose drawn yaws span -90..90 degrees."""
    wanted = np.linspace(-85.0, 85.0, n)
    picked: list[int] = []
    for k, yaw in enumerate(wanted):
        # The first sample of identity block k whose yaw is nearest the wanted one.
        block = range(k * engine.SAMPLES_PER_IDENTITY, (k + 1) * engine.SAMPLES_PER_IDENTITY)
        angles = np.array([poses.sample_pose(engine.sample_rng(seed, i, split)) for i in block])
        # Moderate pitch and roll: the sheet is about yaw, the neck and the faces.
        cost = np.abs(angles[:, 1] - yaw) + 100.0 * (np.abs(angles[:, [0, 2]]).max(axis=1) > 25)
        picked.append(block[int(np.argmin(cost))])
    return picked


def render_row(indices: list[int], seed: int, version: str, assets: str, split: str,
               size: int) -> tuple[np.ndarray, list[float]]:
    """One ``(size, n * size, 3)`` BGR row of renders and their yaws."""
    heads = engine.HeadSource(assets, version=version)
    tiles, yaws = [], []
    for i in indices:
        s = engine.render_sample(i, seed, size, split, heads=heads)
        tiles.append(s.image)
        yaws.append(float(s.angles[1]))
    return np.concatenate(tiles, axis=1), yaws


def real_row(root: str, yaws: list[float], size: int) -> np.ndarray:
    """Real crops of the nearest yaws (``aflw-yaw`` format), one row."""
    from asgpose.datasets import read_dataset

    recs = [r for r in read_dataset(root, "aflw-yaw") if r.yaw_deg is not None]
    have = np.array([r.yaw_deg for r in recs])
    tiles = []
    for y in yaws:
        img = cv2.imread(str(recs[int(np.argmin(np.abs(have - y)))].image))
        tiles.append(cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA))
    return np.concatenate(tiles, axis=1)


def label(row: np.ndarray, text: str) -> np.ndarray:
    """The row with its name written in its top left corner."""
    out = row.copy()
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def write_png(path: Path, img: np.ndarray) -> None:
    """PNG of a BGR image, as a 256-colour palette where Pillow is installed (a third of the
    bytes: the committed sheet stays small)."""
    try:
        from PIL import Image
    except ImportError:
        cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        return
    rgb = Image.fromarray(np.ascontiguousarray(img[..., ::-1]))
    rgb.quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        path, optimize=True)


def inside_repo(path: Path) -> bool:
    return REPO in path.resolve().parents or path.resolve() == REPO


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS",
                                                       str(REPO / "../shared/assets/makehuman")))
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--columns", type=int, default=8)
    ap.add_argument("--versions", default="5,6",
                    help="comma-separated engine versions, one row each (default 5,6)")
    ap.add_argument("--rows", type=int, default=2,
                    help="groups of one row per version (other identities)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split", default="val")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--real", default=None, help="aflw-yaw folder: add real crops (local only)")
    a = ap.parse_args()
    versions = [v.strip() for v in a.versions.split(",") if v.strip()]
    bad = [v for v in versions if v not in engine.ENGINE_VERSIONS]
    if not versions or bad:
        ap.error(f"--versions: each of {', '.join(engine.ENGINE_VERSIONS)}, not {a.versions!r}")
    if a.real and inside_repo(a.out):
        ap.error("--real: write the sheet outside the repository (research-only photos)")
    cv2.setNumThreads(1)
    rows = []
    for r in range(a.rows):
        idx = pick_samples(a.columns, a.seed + r, a.split)
        for v in versions:
            row, yaws = render_row(idx, a.seed + r, v, a.assets, a.split, a.size)
            rows.append(label(row, f"v{v}"))
        if a.real:
            rows.append(label(real_row(a.real, yaws, a.size), "real"))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    write_png(a.out, np.concatenate(rows, axis=0))
    print(f"{a.out}: {a.out.stat().st_size // 1024} KB")


if __name__ == "__main__":
    main()
