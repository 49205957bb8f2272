"""Pose models by name, and their checkpoints (see ``docs/ARCHITECTURE.md``).

>>> model = create_model("asg", backbone="resnet18", target="asg", adaptive=True)
>>> out = model(x)            # {"matrix": (B, 3, 3), "asg": (B, 3, 2), "logits": (B, 3, M), ...}
>>> parts = model.loss(out, R_true)   # {"total", "kl", "mse", ...}

Names: ``asg`` (the paper; variants by config ``target="asg"|"sg"|"official"``,
``adaptive=True|False``), ``sg`` and ``asg_fixed`` (shorthands for those two ablations), and
the regression ablations ``euler``, ``quaternion``, ``lie``, ``matrix``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from asgpose.atomic import atomic_path
from asgpose.models.asg_ldl import ASGLDL
from asgpose.models.backbones import BACKBONES, build_backbone
from asgpose.models.base import PoseModel
from asgpose.models.regression import DIMS, RegressionModel

__all__ = ["ASGLDL", "BACKBONES", "MODEL_NAMES", "PoseModel", "RegressionModel",
           "build_backbone", "create_model", "load_checkpoint", "save_checkpoint"]

#: Shorthand names -> the ``asg`` config they stand for.
_ASG_ALIASES: dict[str, dict[str, Any]] = {
    "asg": {},
    "sg": {"target": "sg"},
    "asg_fixed": {"adaptive": False},
}

MODEL_NAMES = (*_ASG_ALIASES, *DIMS)


def create_model(name: str, **config: Any) -> PoseModel:
    """Build a model by name from a plain config (keys of the model class's ``__init__``).

    ``model.config`` recreates it: ``create_model(**model.config)`` (its ``name`` included).
    Raises ``ValueError`` for an unknown name or config key.
    """
    config = dict(config)
    if name in _ASG_ALIASES:
        cfg = {**_ASG_ALIASES[name], **config}
        _check_keys(name, cfg, ASGLDL)
        return ASGLDL(**cfg)
    if name in DIMS:
        _check_keys(name, config, RegressionModel, skip=("name",))
        return RegressionModel(name, **config)
    raise ValueError(f"unknown model {name!r}; expected one of {MODEL_NAMES}")


def _check_keys(name: str, cfg: dict[str, Any], cls: type, skip: tuple[str, ...] = ()) -> None:
    import inspect

    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", *skip}
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ValueError(f"model {name!r} has no config key(s) {unknown}; "
                         f"allowed: {sorted(allowed)}")


def save_checkpoint(path: str | Path, model: PoseModel, **extra: Any) -> Path:
    """Write ``{"model_config", "state_dict", **extra}`` atomically (temp file + rename).

    ``extra`` must hold only what ``torch.load(weights_only=True)`` accepts: tensors,
    numbers, strings, lists, tuples and dicts of them.
    """
    payload = {"model_config": dict(model.config), "state_dict": model.state_dict(), **extra}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu"
                    ) -> tuple[PoseModel, dict[str, Any]]:
    """Rebuild the model of a checkpoint in eval mode. -> ``(model, checkpoint dict)``.

    Loaded with ``weights_only=True``: a checkpoint cannot run code. The backbone's
    ``pretrained`` path is not reopened (the state dict already holds the weights).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises several types for a corrupt or foreign file
        raise ValueError(f"{path} is not a readable asgpose checkpoint: {e}") from e
    if not isinstance(ckpt, dict) or "model_config" not in ckpt or "state_dict" not in ckpt:
        raise ValueError(f"{path} is not an asgpose checkpoint (no model_config / state_dict)")
    cfg = dict(ckpt["model_config"])
    name = cfg.pop("name")
    cfg["pretrained"] = None
    model = create_model(name, **cfg)
    model.load_state_dict(ckpt["state_dict"])
    model.config["pretrained"] = ckpt["model_config"].get("pretrained")
    model.eval()
    return model, ckpt
