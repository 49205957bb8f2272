"""The order and the random draws of training samples: pure functions of ``(seed, epoch, index)``.

Two choices make a resumed run exact whatever the number of data-loader workers:

* the sample order of an epoch is a pure function of ``(seed, epoch)`` (``DistributedSampler``
  with ``set_epoch``), and a resumed epoch skips the samples already seen (:class:`SkipSampler`);
* every sample's augmentation is seeded from ``(seed, epoch, index)`` (:class:`EpochSeeded`),
  so it does not depend on which worker draws it or on how many batches came before.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler


class SkipSampler(Sampler[int]):
    """The indices of ``base`` at positions ``[skip, stop)``: resumes an epoch mid-way, and
    cuts one slice of a pass (``stop`` None: to the end)."""

    def __init__(self, base, skip: int = 0, stop: int | None = None):
        self.base, self.skip, self.stop = base, int(skip), stop

    def __iter__(self) -> Iterator[int]:
        for i, idx in enumerate(self.base):
            if self.stop is not None and i >= self.stop:
                return
            if i >= self.skip:
                yield idx

    def __len__(self) -> int:
        n = len(self.base)  # type: ignore[arg-type]
        if self.stop is not None:
            n = min(n, self.stop)
        return max(n - self.skip, 0)


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """A 32-bit seed that depends only on ``(seed, epoch, index)``."""
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


class EpochSeeded(Dataset):
    """Wraps a dataset so that item ``i`` of epoch ``e`` is drawn with python, numpy and torch
    global RNGs seeded from ``(seed, e, i)``; the caller's RNG states are left untouched.

    Set :attr:`epoch` before creating each epoch's ``DataLoader`` iterator (non-persistent
    workers receive a fresh copy of the wrapper).
    """

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset, self.seed, self.epoch = dataset, int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        """Also forwarded to the wrapped dataset when it has ``set_epoch``."""
        self.epoch = int(epoch)
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(self.epoch)

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, index: int):
        s = sample_seed(self.seed, self.epoch, int(index))
        py, npy = random.getstate(), np.random.get_state()
        with torch.random.fork_rng(devices=[]):
            random.seed(s)
            np.random.seed(s)
            # The CPU generator only: torch.manual_seed also queues a CUDA seed, which on a
            # CUDA build of torch records a stack trace per call, for every sample.
            torch.default_generator.manual_seed(s)
            try:
                return self.dataset[index]
            finally:
                random.setstate(py)
                np.random.set_state(npy)
