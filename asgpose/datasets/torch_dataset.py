"""Torch ``Dataset`` over :class:`PoseRecord` lists (the only torch module of this package).

Item: ``(x, R)`` with ``x`` ``(3, S, S)`` float32 from :func:`asgpose.preprocess.to_input` of the
protocol crop (augmented when an :class:`AugmentConfig` is given) and ``R`` ``(3, 3)`` float32
(NaN-filled for yaw-only records). Augmentation draws from ``default_rng([seed, epoch, index])``:
reproducible, independent of worker count and order; call :meth:`set_epoch` each epoch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from asgpose import crop, preprocess
from asgpose.datasets.augment import AugmentConfig, augment_sample
from asgpose.datasets.records import PoseRecord, load_image

_NAN_R = np.full((3, 3), np.nan)


class PoseDataset(Dataset):
    """Records -> network inputs and pose matrices."""

    def __init__(
        self,
        records: Sequence[PoseRecord],
        size: int = 224,
        augment: AugmentConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.records = list(records)
        self.size = int(size)
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.records)

    def crop_and_label(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """``(S, S, 3)`` uint8 BGR crop and ``(3, 3)`` float64 label of one item."""
        rec = self.records[index]
        img = load_image(rec)
        R = rec.R if rec.R is not None else _NAN_R
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            return augment_sample(img, rec.box, R, self.size, rng, self.augment)
        return (crop.crop(img, crop.box_or_image(rec.box, img), self.size),
                np.asarray(R, dtype=np.float64))

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        c, R = self.crop_and_label(index)
        x = torch.from_numpy(preprocess.to_input(c)[0])
        return x, torch.from_numpy(np.asarray(R, dtype=np.float32))
