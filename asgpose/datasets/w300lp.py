"""300W-LP reader, and the 3DDFA ``.mat`` label format it shares with AFLW2000-3D.

300W-LP layout: ``ROOT/{AFW,AFW_Flip,HELEN,...}/NAME.jpg`` + ``NAME.mat``; the ``landmarks/``
folder (other ``.mat`` files without ``Pose_Para``) is skipped. Each ``.mat`` holds
``Pose_Para`` ``(1, 7)`` = ``[pitch, yaw, roll, tx, ty, tz, scale]`` (angles in radians, already
the project convention) and ``pt2d`` ``(2, 68)``. Its ``roi`` does not match the image: unused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io as sio

from asgpose import crop, geometry
from asgpose.datasets.records import PoseRecord, image_size, keep_within


@dataclass
class MatLabel:
    """Parsed 3DDFA ``.mat``: ``angles_deg`` pitch, yaw, roll; ``pt2d`` (N, 2), x = -1: missing."""

    angles_deg: np.ndarray
    pt2d: np.ndarray | None
    pt3d_68: np.ndarray | None


def read_mat_label(path: Path) -> MatLabel:
    """Read one 3DDFA label file (300W-LP, AFLW2000-3D)."""
    try:
        m = sio.loadmat(str(path), variable_names=["Pose_Para", "pt2d", "pt3d_68"])
    except Exception as e:  # scipy raises several types for corrupt files
        raise ValueError(f"cannot parse {path}: {e}") from None
    if "Pose_Para" not in m:
        raise ValueError(f"{path} has no Pose_Para")
    pose = np.asarray(m["Pose_Para"], dtype=np.float64).reshape(-1)
    pt2d = np.asarray(m["pt2d"], dtype=np.float64).T if "pt2d" in m else None
    pt3d = np.asarray(m["pt3d_68"], dtype=np.float64).T if "pt3d_68" in m else None
    return MatLabel(np.rad2deg(pose[:3]), pt2d, pt3d)


def record_from_mat(
    mat: Path, image: Path, name: str, margin: float
) -> tuple[PoseRecord, np.ndarray]:
    """One record from a ``.mat`` and its image; also returns the raw angles (for the filter)."""
    lab = read_mat_label(mat)
    box = None
    if lab.pt2d is not None:
        box = crop.landmark_crop_box(lab.pt2d, image_size(image), margin)
    R = geometry.euler_deg_to_matrix(lab.angles_deg)
    return PoseRecord(image, R, float(lab.angles_deg[1]), box, name), lab.angles_deg


def find_mat_pairs(
    root: Path, image_ext: str = ".jpg", skip_dirs: tuple[str, ...] = ()
) -> list[tuple[Path, Path]]:
    """``(mat, image)`` pairs under ``root`` (recursive, sorted), skipping ``skip_dirs`` folders."""
    pairs = []
    for mat in sorted(root.rglob("*.mat")):
        if any(part in skip_dirs for part in mat.relative_to(root).parts[:-1]):
            continue
        img = mat.with_suffix(image_ext)
        if img.exists():
            pairs.append((mat, img))
    return pairs


def read_mat_folder(
    root: Path | str,
    what: str,
    max_abs_deg: float | None,
    margin: float,
    skip_dirs: tuple[str, ...] = (),
    progress: bool = True,
) -> list[PoseRecord]:
    """Shared body of the 300W-LP and AFLW2000 readers."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{what} folder not found: {root}")
    pairs = find_mat_pairs(root, skip_dirs=skip_dirs)
    if not pairs:
        raise ValueError(f"no .mat + .jpg pairs under {root} (is it a {what} folder?)")
    it = pairs
    if progress and len(pairs) > 2000:
        from tqdm import tqdm

        it = tqdm(pairs, desc=f"reading {what}", unit="file")
    recs, angles = [], []
    for mat, img in it:
        name = mat.relative_to(root).with_suffix("").as_posix()
        rec, ang = record_from_mat(mat, img, name, margin)
        recs.append(rec)
        angles.append(ang)
    return keep_within(recs, max_abs_deg, angles)


def read_300wlp(
    root: Path | str,
    max_abs_deg: float | None = None,
    margin: float = crop.LANDMARK_MARGIN,
    progress: bool = True,
) -> list[PoseRecord]:
    """300W-LP -> records; ``box`` = landmark protocol box of the 68 ``pt2d`` points.

    ``max_abs_deg``: drop any |angle| above it (None: keep all; 300W-LP has none above 99).
    """
    return read_mat_folder(root, "300W-LP", max_abs_deg, margin, ("landmarks",), progress)
