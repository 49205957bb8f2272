"""BIWI Kinect Head Pose readers: the raw database and FSA-Net-style ``.npz`` files.

Raw layout: ``ROOT[/hpdb]/NN/frame_XXXXX_rgb.png`` + ``frame_XXXXX_pose.txt`` (+ ``NN/rgb.cal``).
``_pose.txt``: a 3x3 head orientation matrix (3 rows), then the head centre in mm in the depth
camera frame. The matrix is the head orientation in the camera frame (a ``Q`` matrix, see
``docs/CONVENTIONS.md``): ``R = geometry.from_biwi(M)``. As in the usual protocol the ~1 deg
rotation between depth and RGB cameras is ignored for the label.

Crop box (no landmarks in BIWI): the head centre is mapped into the RGB camera with ``rgb.cal``
(``K (R_cal c + T_cal)``) and a square of ``box_mm`` millimetres at that depth is taken around it.
The default 300 mm matches the landmark protocol crop: on the AFLW2000 fixtures that crop's side
(geometric mean of width and height) is 3.36 outer-eye-corner distances, i.e. ~300 mm for the
adult mean of ~90 mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.datasets.records import PROTOCOL_MAX_ABS_DEG, PoseRecord, keep_within

#: Side of the BIWI crop square in millimetres at the head centre's depth (see module doc).
BIWI_BOX_MM = 300.0


def read_biwi_pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``frame_XXXXX_pose.txt`` -> (``(3, 3)`` BIWI matrix, ``(3,)`` head centre in mm)."""
    try:
        v = np.array(Path(path).read_text().split(), dtype=np.float64)
    except ValueError:
        raise ValueError(f"not a BIWI pose file (non-numeric): {path}") from None
    if v.size != 12:
        raise ValueError(f"not a BIWI pose file (expected 12 numbers, got {v.size}): {path}")
    return v[:9].reshape(3, 3), v[9:]


def read_biwi_calibration(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rgb.cal`` -> (K ``(3, 3)``, R ``(3, 3)``, T ``(3,)``): depth-camera mm -> RGB camera."""
    try:
        v = np.array(Path(path).read_text().split(), dtype=np.float64)
    except ValueError:
        raise ValueError(f"not a BIWI calibration file: {path}") from None
    if v.size < 25:
        raise ValueError(
            f"not a BIWI calibration file (expected >= 25 numbers, got {v.size}): {path}"
        )
    return v[:9].reshape(3, 3), v[13:22].reshape(3, 3), v[22:25]


def biwi_box(
    centre_mm: np.ndarray,
    K: np.ndarray,
    R_cal: np.ndarray,
    T_cal: np.ndarray,
    box_mm: float = BIWI_BOX_MM,
) -> np.ndarray:
    """Square crop box ``(4,)`` of ``box_mm`` around the projected head centre."""
    p = R_cal @ np.asarray(centre_mm, dtype=np.float64) + T_cal
    u, v = (K[0, 0] * p[0] + K[0, 2] * p[2]) / p[2], (K[1, 1] * p[1] + K[1, 2] * p[2]) / p[2]
    half = 0.5 * box_mm * 0.5 * (K[0, 0] + K[1, 1]) / p[2]
    return np.array([u - half, v - half, u + half, v + half])


def read_biwi(
    root: Path | str, max_abs_deg: float | None = PROTOCOL_MAX_ABS_DEG, box_mm: float = BIWI_BOX_MM
) -> list[PoseRecord]:
    """Raw BIWI database -> records (``box``: see module doc; None if ``rgb.cal`` is missing)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"BIWI folder not found: {root}")
    recs = []
    cal_cache: dict[Path, tuple | None] = {}
    for pose_file in sorted(root.rglob("frame_*_pose.txt")):
        img = pose_file.with_name(pose_file.name.replace("_pose.txt", "_rgb.png"))
        if not img.exists():
            continue
        M, centre = read_biwi_pose(pose_file)
        R = geometry.nearest_rotation(geometry.from_biwi(M))
        cal_path = pose_file.parent / "rgb.cal"
        if cal_path not in cal_cache:
            cal_cache[cal_path] = read_biwi_calibration(cal_path) if cal_path.exists() else None
        cal = cal_cache[cal_path]
        box = None if cal is None else biwi_box(centre, *cal, box_mm=box_mm)
        name = f"{pose_file.parent.name}/{pose_file.name[: -len('_pose.txt')]}"
        recs.append(PoseRecord(img, R, float(geometry.matrix_to_euler_deg(R)[1]), box, name))
    if not recs:
        raise ValueError(
            f"no frame_*_pose.txt with a matching _rgb.png under {root} (is it BIWI hpdb?)"
        )
    return keep_within(recs, max_abs_deg)


def read_biwi_npz(
    path: Path | str, max_abs_deg: float | None = PROTOCOL_MAX_ABS_DEG
) -> list[PoseRecord]:
    """FSA-Net-style ``.npz``: ``image`` (N, 64, 64, 3) BGR crops, ``pose`` (N, 3) yaw, pitch, roll.

    The angles are already in the project convention (FSA-Net's BIWI recipe); the whole
    stored image is the crop (``box`` None). ``index`` is the row in the arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"BIWI .npz file not found: {path}")
    try:
        with np.load(path) as z:
            if "image" not in z or "pose" not in z:
                raise ValueError(f"{path} lacks the 'image' and 'pose' arrays of an FSA-Net .npz")
            pose = np.asarray(z["pose"], dtype=np.float64)
            n_img = len(z["image"])
    except (OSError, EOFError) as e:
        raise ValueError(f"cannot read {path} as .npz: {e}") from None
    if pose.ndim != 2 or pose.shape[1] != 3 or len(pose) != n_img:
        raise ValueError(f"{path}: 'pose' must be (N, 3) matching 'image', got {pose.shape}")
    pyr = pose[:, [1, 0, 2]]
    recs = [
        PoseRecord(
            path,
            geometry.euler_deg_to_matrix(pyr[k]),
            float(pyr[k, 1]),
            None,
            f"{path.stem}/{k:06d}",
            index=k,
        )
        for k in range(len(pose))
    ]
    return keep_within(recs, max_abs_deg, list(pyr))
