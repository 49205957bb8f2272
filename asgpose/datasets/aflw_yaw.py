"""``aflw-yaw-val`` reader: 120x120 AFLW crops with yaw labels only.

Layout: ``ROOT/labels.csv`` (``name,yaw_deg,...``) and ``ROOT/AFLW_GT_crop/NAME``. The yaw is
in the project convention; the whole crop is the network input (``box`` None), ``R`` None.
``ROOT/peer_mediapipe_pose.csv`` (``name,mp_pitch,mp_yaw,mp_roll``, degrees, same convention;
empty where the peer found no face), when present, becomes the records' ``peer_deg``: a
peer's estimate for pitch and roll bias checks, never a label.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from asgpose.datasets.records import PROTOCOL_MAX_ABS_DEG, PoseRecord, keep_within

IMAGE_DIR = "AFLW_GT_crop"
PEER_FILE = "peer_mediapipe_pose.csv"
PEER_COLUMNS = ("mp_pitch", "mp_yaw", "mp_roll")


def read_peer(path: Path) -> dict[str, np.ndarray]:
    """``name -> (3,)`` peer (pitch, yaw, roll) degrees; rows with empty cells are left out."""
    out: dict[str, np.ndarray] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if not {"name", *PEER_COLUMNS} <= set(reader.fieldnames or ()):
            raise ValueError(f"{path}: needs columns name,{','.join(PEER_COLUMNS)}")
        for line, row in enumerate(reader, start=2):
            cells = [(row[c] or "").strip() for c in PEER_COLUMNS]
            if not all(cells):
                continue
            try:
                out[row["name"]] = np.array([float(c) for c in cells])
            except ValueError:
                raise ValueError(f"{path}:{line}: non-numeric peer angle") from None
    return out


def read_aflw_yaw(
    root: Path | str, max_abs_deg: float | None = PROTOCOL_MAX_ABS_DEG
) -> list[PoseRecord]:
    """aflw-yaw-val folder -> yaw-only records."""
    root = Path(root)
    labels = root / "labels.csv"
    if not labels.is_file():
        raise FileNotFoundError(f"aflw-yaw labels not found: {labels}")
    image_dir = root / IMAGE_DIR if (root / IMAGE_DIR).is_dir() else root
    recs = []
    with open(labels, newline="") as f:
        reader = csv.DictReader(f)
        if not {"name", "yaw_deg"} <= set(reader.fieldnames or ()):
            raise ValueError(f"{labels}: needs columns name,yaw_deg")
        for line, row in enumerate(reader, start=2):
            try:
                yaw = float(row["yaw_deg"])
            except (TypeError, ValueError):
                raise ValueError(f"{labels}:{line}: non-numeric yaw_deg") from None
            recs.append(PoseRecord(image_dir / row["name"], None, yaw, None, row["name"]))
    if not recs:
        raise ValueError(f"{labels} has no rows")
    if (root / PEER_FILE).is_file():
        peer = read_peer(root / PEER_FILE)
        for r in recs:
            r.peer_deg = peer.get(r.name)
    return keep_within(recs, max_abs_deg)
