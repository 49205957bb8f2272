"""AFLW2000-3D reader: ``ROOT/imageNNNNN.jpg`` + ``imageNNNNN.mat`` (3DDFA format).

FSA-Net protocol crop: the box of the *visible* ``pt2d`` points (2x21, three files 2x23;
missing points stored as x = -1), grown by 0.6 of its size on each side, clipped to the image.
The protocol drops the 31 images with any |angle| > 99 deg, leaving 1969.
"""

from __future__ import annotations

from pathlib import Path

from asgpose import crop
from asgpose.datasets.records import PROTOCOL_MAX_ABS_DEG, PoseRecord
from asgpose.datasets.w300lp import read_mat_folder


def read_aflw2000(
    root: Path | str,
    max_abs_deg: float | None = PROTOCOL_MAX_ABS_DEG,
    margin: float = crop.LANDMARK_MARGIN,
    progress: bool = True,
) -> list[PoseRecord]:
    """AFLW2000-3D -> records (``box``: the FSA-Net landmark crop, clipped to the image)."""
    return read_mat_folder(root, "AFLW2000", max_abs_deg, margin, (), progress)
