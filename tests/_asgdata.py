"""Tiny generated datasets and models for the train / eval / export tests (no real data)."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

#: (pitch, yaw, roll) degrees: |yaw| covers the three bins [0,30), [30,60), [60,99].
ANGLES = np.array([
    [5.0, 10.0, -3.0], [-12.0, -25.0, 4.0], [20.0, 40.0, 10.0], [0.0, -55.0, -8.0],
    [-8.0, 70.0, 2.0], [15.0, -85.0, 12.0], [3.0, 0.0, 0.0], [-20.0, 35.0, -15.0],
])


def write_csv_dataset(root: Path, n: int = 8, size: int = 40, seed: int = 0,
                      with_box: bool = False) -> np.ndarray:
    """``root/labels.csv`` + ``n`` noise images (red channel drifts with yaw).

    -> ``(n, 3)`` the (pitch, yaw, roll) labels written."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    angles = np.resize(ANGLES, (n, 3)) + rng.uniform(-1, 1, size=(n, 3))
    rows = []
    for i, (p, y, r) in enumerate(angles):
        img = rng.integers(0, 255, size=(size, size, 3), dtype=np.uint8)
        img[..., 2] = np.uint8(np.clip(128 + y, 0, 255))
        name = f"img{i:03d}.png"
        cv2.imwrite(str(root / name), img)
        row = {"image": name, "pitch": f"{p:.6f}", "yaw": f"{y:.6f}", "roll": f"{r:.6f}"}
        if with_box:
            row.update({"x0": "2", "y0": "3", "x1": str(size - 2), "y1": str(size - 4)})
        rows.append(row)
    with open(root / "labels.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return angles


def write_yaw_dataset(root: Path, yaws: list[float], size: int = 32) -> None:
    """aflw-yaw layout: ``root/labels.csv`` (name,yaw_deg) + ``root/AFLW_GT_crop/NAME``."""
    (root / "AFLW_GT_crop").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    with open(root / "labels.csv", "w", newline="") as f:
        f.write("name,yaw_deg\n")
        for i, y in enumerate(yaws):
            name = f"image{i:05d}.jpg"
            img = rng.integers(0, 255, size=(size, size, 3), dtype=np.uint8)
            cv2.imwrite(str(root / "AFLW_GT_crop" / name), img)
            f.write(f"{name},{y}\n")


def tiny_config(train_root: Path, val_root: Path | None = None, **train_overrides) -> dict:
    """A config for the tiny backbone at 32 px, single-threaded data loading."""
    from asgpose.config import DEFAULTS, merge_config

    cfg = merge_config(DEFAULTS, {
        "seed": 3,
        "model": {"name": "asg", "backbone": "tiny", "input_size": 32, "lattice_size": 60},
        "data": {"train": [{"format": "csv", "root": str(train_root)}],
                 "val": None if val_root is None else {"format": "csv", "root": str(val_root)},
                 "aug": {}, "num_workers": 0, "pipeline": "sample"},
        "train": {"epochs": 2, "batch_size": 4, "checkpoint_every_steps": 0, "lr": 1e-3,
                  # fp32 whatever the CPU (amp "auto" would follow it): tests compare runs.
                  "amp": False,
                  "val_batch_size": 8},
    })
    cfg["train"].update(train_overrides)
    return cfg
