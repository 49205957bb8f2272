"""Training checkpoints: what ``last.pt`` holds, RNG states, and reading one back.

``last.pt`` holds model, optimizer, scheduler, the RNG states of torch, numpy and python, the
run's own config and its position (epoch, step in epoch): enough to continue exactly.
``best.pt`` is a model checkpoint (:func:`asgpose.models.save_checkpoint`) with the
validation figures that chose it. Both are written atomically (temp file + rename), and
load with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from asgpose.atomic import atomic_path
from asgpose.config import ConfigError

CHECKPOINT_VERSION = 1


def capture_rng() -> dict[str, Any]:
    """RNG states of python, numpy, torch (and CUDA) as ``weights_only``-loadable values."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def save_atomic(obj: Any, path: str | Path) -> None:
    """``torch.save`` through :func:`asgpose.atomic.atomic_path`: a kill mid-write leaves the
    previous file intact."""
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def training_checkpoint(model: nn.Module, optimizer, scheduler, cfg: dict[str, Any],
                        state: dict[str, Any], ema=None) -> dict[str, Any]:
    """The ``last.pt`` payload. ``cfg``: the run's config as a plain dict."""
    out = {
        "version": CHECKPOINT_VERSION,
        "model_config": dict(model.config),
        "state_dict": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "rng": capture_rng(),
        "train_config": cfg,
        **state,
    }
    if ema is not None:
        out["ema"] = ema.state_dict()
    return out


def read_training_checkpoint(path: str | Path) -> dict[str, Any]:
    """``last.pt`` loaded (``weights_only``), or :class:`ConfigError` saying why not."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--resume: no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - a truncated or foreign file
        raise ConfigError(f"--resume: {path} is not readable: {e}") from e
    if not isinstance(ckpt, dict) or "train_config" not in ckpt:
        raise ConfigError(f"--resume: {path} is not a training checkpoint")
    return ckpt
