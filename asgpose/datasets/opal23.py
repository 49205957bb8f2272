"""opal23 annotation files: ``;``-separated rows ``image;x_min;y_min;w;h;yaw;pitch;roll``.

The header line starts with ``#`` (``#;image;x_min;...``); angles are in degrees.

Used by pcr-upm/opal23_headpose for CMU Panoptic, AFLW2000 and BIWI. Their **yaw is negated**
with respect to the project convention (checked on AFLW2000 to 3e-5 deg and on a BIWI frame);
pitch and roll agree. ``box`` is the annotation's face box (not the landmark protocol crop).
Image paths are relative to the annotation file's folder unless ``image_root`` is given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.datasets.records import PoseRecord, keep_within


def read_opal23(
    path: Path | str, max_abs_deg: float | None = None, image_root: Path | str | None = None
) -> list[PoseRecord]:
    """opal23 annotation file (or a folder holding exactly one ``*.txt``) -> records."""
    path = Path(path)
    if path.is_dir():
        txts = sorted(path.glob("*.txt"))
        if len(txts) != 1:
            raise ValueError(f"{path}: expected one opal23 .txt annotation file, found {len(txts)}")
        path = txts[0]
    if not path.is_file():
        raise FileNotFoundError(f"opal23 annotation file not found: {path}")
    base = Path(image_root) if image_root is not None else path.parent
    recs, angles = [], []
    for line, text in enumerate(path.read_text().splitlines(), start=1):
        if not text.strip() or text.startswith("#"):
            continue
        f = text.split(";")
        if len(f) != 8:
            raise ValueError(f"{path}:{line}: expected 8 ';'-separated fields, got {len(f)}")
        try:
            x, y, w, h, yaw_o, pitch, roll = (float(v) for v in f[1:8])
        except ValueError:
            raise ValueError(f"{path}:{line}: non-numeric box or angle") from None
        pyr = np.array([pitch, -yaw_o, roll])
        recs.append(
            PoseRecord(
                base / f[0],
                geometry.euler_deg_to_matrix(pyr),
                float(pyr[1]),
                np.array([x, y, x + w, y + h]),
                f[0],
            )
        )
        angles.append(pyr)
    if not recs:
        raise ValueError(f"{path} has no annotation rows")
    return keep_within(recs, max_abs_deg, angles)
