"""``aflw-yaw-val`` reader: 120x120 AFLW crops with yaw labels only.

Layout: ``ROOT/labels.csv`` (``name,yaw_deg,...``) and ``ROOT/AFLW_GT_crop/NAME``. The yaw is
in the project convention; the whole crop is the network input (``box`` None), ``R`` None.
"""

from __future__ import annotations

import csv
from pathlib import Path

from asgpose.datasets.records import PROTOCOL_MAX_ABS_DEG, PoseRecord, keep_within

IMAGE_DIR = "AFLW_GT_crop"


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
    return keep_within(recs, max_abs_deg)
