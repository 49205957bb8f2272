"""Dataset readers: every format -> ``list[PoseRecord]`` in the project convention.

``read_dataset(root, format)`` is the one entry point. Torch-free; the torch ``Dataset`` lives
in :mod:`asgpose.datasets.torch_dataset` (import it explicitly).

Formats: ``300wlp``, ``aflw2000``, ``biwi`` (raw hpdb), ``biwi-npz`` (FSA-Net ``.npz``), ``csv``
(see ``docs/ARCHITECTURE.md``; also ``asgpose synth`` output), ``aflw-yaw`` (aflw-yaw-val),
``opal23`` (opal23 annotation files, yaw negated on read).
"""

from __future__ import annotations

from pathlib import Path

from asgpose.datasets.records import PROTOCOL_MAX_ABS_DEG, PoseRecord, keep_within, load_image

__all__ = [
    "canonical_format",
    "FORMATS",
    "PROTOCOL_MAX_ABS_DEG",
    "PoseRecord",
    "keep_within",
    "load_image",
    "read_dataset",
]

#: Canonical format names -> whether the benchmark |angle| <= 99 filter is on by default.
FORMATS: dict[str, bool] = {
    "300wlp": False,
    "aflw2000": True,
    "biwi": True,
    "biwi-npz": True,
    "csv": False,
    "aflw-yaw": True,
    "opal23": False,
}
_ALIASES = {
    "300w-lp": "300wlp",
    "300w_lp": "300wlp",
    "w300lp": "300wlp",
    "aflw2000-3d": "aflw2000",
    "aflw": "aflw2000",
    "biwi_npz": "biwi-npz",
    "npz": "biwi-npz",
    "aflw-yaw-val": "aflw-yaw",
    "aflw_yaw": "aflw-yaw",
    "panoptic": "opal23",
}

_DEFAULT = object()


def canonical_format(format: str) -> str:
    """Normalise a format name (case, aliases); ValueError for unknown ones."""
    f = format.strip().lower()
    f = _ALIASES.get(f, f)
    if f not in FORMATS:
        raise ValueError(f"unknown dataset format {format!r}; choose one of {', '.join(FORMATS)}")
    return f


def read_dataset(
    root: Path | str, format: str, max_abs_deg: float | None | object = _DEFAULT, **options
) -> list[PoseRecord]:
    """Read a dataset. ``max_abs_deg``: drop samples with any |angle| above it; None keeps all;
    by default 99 for the benchmark formats (aflw2000, biwi, biwi-npz, aflw-yaw), None otherwise.
    ``options`` go to the format's reader (``margin`` for 300wlp/aflw2000, ``box_mm`` for biwi).
    """
    fmt = canonical_format(format)
    if max_abs_deg is _DEFAULT:
        max_abs_deg = PROTOCOL_MAX_ABS_DEG if FORMATS[fmt] else None
    root = Path(root)
    if fmt == "300wlp":
        from asgpose.datasets.w300lp import read_300wlp as reader
    elif fmt == "aflw2000":
        from asgpose.datasets.aflw2000 import read_aflw2000 as reader
    elif fmt == "biwi":
        from asgpose.datasets.biwi import read_biwi as reader
    elif fmt == "biwi-npz":
        from asgpose.datasets.biwi import read_biwi_npz as reader
    elif fmt == "csv":
        from asgpose.datasets.csvfolder import read_csv_dataset as reader
    elif fmt == "aflw-yaw":
        from asgpose.datasets.aflw_yaw import read_aflw_yaw as reader
    else:
        from asgpose.datasets.opal23 import read_opal23 as reader
    return reader(root, max_abs_deg=max_abs_deg, **options)
