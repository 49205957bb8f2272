"""On-the-fly synthetic data for the trainer (a torch module: imports torch).

Samples are rendered inside the DataLoader workers by :func:`asgpose.synth.engine.render_sample`,
so an epoch needs no disk. Both datasets yield ``(x, R)``: ``x`` ``(3, S, S)`` float32 from
``asgpose.preprocess.to_input`` and ``R`` ``(3, 3)`` float32, the label.

* :class:`SynthDataset`: map-style, item ``i`` = sample ``offset + i`` (deterministic).
* :class:`SynthStream`: iterable, endless or of fixed length; each worker renders whole blocks of
  ``SAMPLES_PER_IDENTITY`` consecutive samples (head cache hits), blocks in a per-epoch shuffled
  order. ``set_epoch(e)`` moves to fresh samples each epoch (index space ``[e * n, (e+1) * n)``).

Both take ``version``: the engine version of the heads (``engine.ENGINE_VERSIONS``; default the
current one).

Shuffling a :class:`SynthDataset` index by index defeats the head cache (every item would build
a new head, ~100 ms): prefer :class:`SynthStream`, or sample whole identity blocks. The samples
are already in random poses, so block order is the only order that matters. DataLoader workers:
``multiprocessing_context="spawn"`` is the safe choice once the parent has used OpenCV threads
(the dataset writer uses spawn for that reason); each worker loads the assets once.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from asgpose.preprocess import to_input
from asgpose.synth.engine import SAMPLES_PER_IDENTITY, VERSION, HeadSource, render_sample


def _tensors(index: int, seed: int, size: int, split: str, heads: HeadSource
             ) -> tuple[torch.Tensor, torch.Tensor]:
    s = render_sample(index, seed, size, split, heads=heads)
    x = torch.from_numpy(to_input(s.image)[0])
    return x, torch.from_numpy(s.R.astype(np.float32))


class SynthDataset(Dataset):
    """Map-style: ``ds[i]`` renders sample ``offset + i`` of ``(seed, split)``."""

    def __init__(self, n: int, seed: int = 0, size: int = 128, split: str = "train",
                 assets: str | Path | None = None, offset: int = 0, version: str = VERSION):
        self.n, self.seed, self.size, self.split = int(n), int(seed), int(size), split
        self.assets, self.offset, self.version = assets, int(offset), version
        self._heads: HeadSource | None = None

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        if not 0 <= i < self.n:
            raise IndexError(i)
        if self._heads is None:  # built lazily: one cache per worker process
            self._heads = HeadSource(self.assets, version=self.version)
        return _tensors(self.offset + int(i), self.seed, self.size, self.split, self._heads)


class SynthStream(IterableDataset):
    """Iterable: ``n`` samples per epoch (``n=None``: endless), split across DataLoader workers."""

    def __init__(self, n: int | None = None, seed: int = 0, size: int = 128, split: str = "train",
                 assets: str | Path | None = None, shuffle_blocks: bool = True,
                 version: str = VERSION):
        self.n, self.seed, self.size, self.split = n, int(seed), int(size), split
        self.assets, self.shuffle_blocks, self.version = assets, shuffle_blocks, version
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        if self.n is None:
            raise TypeError("endless stream has no length")
        return self.n

    def _blocks(self, wid: int, nw: int):
        b = SAMPLES_PER_IDENTITY
        if self.n is None:
            k = wid
            while True:
                yield range(k * b, (k + 1) * b)
                k += nw
        n_blocks = (self.n + b - 1) // b
        order = np.arange(n_blocks)
        if self.shuffle_blocks:
            np.random.default_rng([self.seed, self.epoch]).shuffle(order)
        base = self.epoch * self.n
        for k in order[wid::nw]:
            lo = int(k) * b
            yield range(base + lo, base + min(lo + b, self.n))

    def __iter__(self):
        cv2.setNumThreads(1)  # one render per worker process; no oversubscription
        info = get_worker_info()
        wid, nw = (0, 1) if info is None else (info.id, info.num_workers)
        heads = HeadSource(self.assets, version=self.version)
        for block in self._blocks(wid, nw):
            for i in block:
                yield _tensors(i, self.seed, self.size, self.split, heads)
