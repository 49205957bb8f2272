"""Generic CSV labels (``--format csv``), also what ``asgpose synth`` writes.

Columns: ``image`` (path relative to the CSV) and either ``pitch,yaw,roll`` (degrees, project
convention) or ``r00,r01,...,r22`` (the pose matrix row by row); optional ``x0,y0,x1,y1`` crop
box in image pixels (all four or none; empty cells: no box). Extra columns are ignored.
An optional ``points.npy`` beside a CSV holds its rows' face points, ``(n, K, 3)`` float32
``(x, y, visible)`` in image pixels, in row order (``asgpose synth`` writes one per shard).

``root`` may be a CSV file, a folder with ``labels.csv``, or a folder of shard sub-folders each
holding a ``labels.csv`` (read in sorted order).
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.datasets.records import PoseRecord, keep_within

LABELS_NAME = "labels.csv"
EULER_COLUMNS = ("pitch", "yaw", "roll")
MATRIX_COLUMNS = tuple(f"r{i}{j}" for i in range(3) for j in range(3))
BOX_COLUMNS = ("x0", "y0", "x1", "y1")
POINTS_NAME = "points.npy"


def find_label_files(root: Path) -> list[Path]:
    """The CSV files a root stands for (see module doc)."""
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise FileNotFoundError(f"CSV dataset not found: {root}")
    if (root / LABELS_NAME).is_file():
        return [root / LABELS_NAME]
    shards = sorted(p / LABELS_NAME for p in root.iterdir() if (p / LABELS_NAME).is_file())
    if not shards:
        raise ValueError(f"no {LABELS_NAME} in {root} or in its sub-folders")
    return shards


def _floats(row: dict, cols: tuple[str, ...], where: str) -> np.ndarray:
    try:
        return np.array([float(row[c]) for c in cols])
    except (TypeError, ValueError):
        raise ValueError(f"{where}: non-numeric value in columns {','.join(cols)}") from None


def read_csv_file(
    path: Path, name_prefix: str = ""
) -> tuple[list[PoseRecord], list[np.ndarray | None]]:
    """One CSV -> records and the raw Euler angles (None for matrix rows)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = set(reader.fieldnames or ())
        if "image" not in cols:
            raise ValueError(f"{path}: missing 'image' column")
        has_euler = set(EULER_COLUMNS) <= cols
        has_matrix = set(MATRIX_COLUMNS) <= cols
        if not (has_euler or has_matrix):
            raise ValueError(f"{path}: needs columns pitch,yaw,roll or r00..r22")
        has_box = set(BOX_COLUMNS) <= cols
        recs, angles = [], []
        for line, row in enumerate(reader, start=2):
            where = f"{path}:{line}"
            if has_matrix:
                R = geometry.nearest_rotation(_floats(row, MATRIX_COLUMNS, where).reshape(3, 3))
                ang = None
                yaw = float(geometry.matrix_to_euler_deg(R)[1])
            else:
                ang = _floats(row, EULER_COLUMNS, where)
                R = geometry.euler_deg_to_matrix(ang)
                yaw = float(ang[1])
            box = None
            if has_box and all((row[c] or "").strip() for c in BOX_COLUMNS):
                box = _floats(row, BOX_COLUMNS, where)
            rel = (row["image"] or "").strip()
            if not rel:
                raise ValueError(f"{where}: empty 'image' cell")
            recs.append(
                PoseRecord(path.parent / rel, R, yaw, box, name_prefix + Path(rel).as_posix())
            )
            angles.append(ang)
    return _with_points(recs, path.parent / POINTS_NAME), angles


def _with_points(recs: list[PoseRecord], path: Path) -> list[PoseRecord]:
    """``recs`` with the rows of ``path`` (:data:`POINTS_NAME`) as their ``points``, when the
    file exists."""
    if not path.is_file():
        return recs
    try:
        pts = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable face points ({e})") from None
    if pts.ndim != 3 or pts.shape[0] != len(recs) or pts.shape[2] != 3:
        raise ValueError(f"{path}: face points of shape {pts.shape}, expected "
                         f"({len(recs)}, K, 3) for the CSV's rows")
    return [replace(r, points=p) for r, p in zip(recs, pts.astype(np.float32), strict=True)]


def read_csv_dataset(root: Path | str, max_abs_deg: float | None = None) -> list[PoseRecord]:
    """CSV file / folder / folder of shards -> records."""
    root = Path(root)
    files = find_label_files(root)
    recs, angles = [], []
    for f in files:
        prefix = "" if len(files) == 1 else f"{f.parent.name}/"
        r, a = read_csv_file(f, prefix)
        recs += r
        angles += a
    return keep_within(recs, max_abs_deg, angles)
