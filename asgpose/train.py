"""Training with PyTorch's own machinery: Adam, ExponentialLR, autocast, DDP, DistributedSampler.

The paper's recipe (ECCV 2022 ASG-LDL): Adam, lr 1e-4, batch 64, 50 epochs, lr x0.95 per epoch,
224 px. The configuration is data (YAML / JSON, ``configs/``), see :data:`DEFAULTS`.

Resuming is exact: a checkpoint holds model, optimizer, scheduler, the RNG states of torch,
numpy and python, the epoch and the position inside the epoch. Two choices make that possible
whatever the number of data-loader workers:

* the sample order of an epoch is a pure function of ``(seed, epoch)`` (``DistributedSampler``
  with ``set_epoch``), and a resumed epoch skips the samples already seen;
* every sample's augmentation is seeded from ``(seed, epoch, index)`` (:class:`EpochSeeded`),
  so it does not depend on which worker draws it or on how many batches came before.

Multi-GPU: ``torchrun --nproc_per_node=N -m asgpose.cli train --config CFG``.
"""

from __future__ import annotations

import copy
import json
import math
import os
import random
import signal
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

#: Paper defaults. Every key can be overridden by the config file or ``--set key=value``.
DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "model": {"name": "asg", "backbone": "resnet18", "input_size": 224, "pretrained": None},
    "data": {
        # List of {format, root}: concatenated. Formats are those of asgpose.datasets.
        "train": [],
        # One {format, root} chosen by the user (a validation split, never the test set), or None.
        "val": None,
        # Passed to asgpose.datasets' augmentation; {} = its defaults, None = no augmentation.
        "aug": {},
        "num_workers": 4,
        # Cap on validation images (None = all): validation runs every epoch.
        "val_limit": None,
        # Extra validation sources evaluated every epoch and logged under their name:
        # a list of {format, root, name[, limit][, reader options]}. They never train.
        "monitor": [],
        # "SOURCE.METRIC" that picks best.pt, e.g. "val.mae" or "aflw-yaw.yaw" (lower is
        # better); "auto": the val source with train.select_metric.
        "select": "auto",
    },
    "train": {
        "epochs": 50,
        "batch_size": 64,
        "lr": 1.0e-4,
        "weight_decay": 0.0,
        "lr_gamma": 0.95,
        # "adam" (the paper) or "adamw" (decoupled weight decay).
        "optimizer": "adam",
        # "exponential": lr x lr_gamma after every epoch (the paper). "cosine": per optimizer
        # step, linear warm-up over warmup_steps, then a cosine from lr to lr * lr_min_ratio at
        # the last step of the last epoch (for training from scratch with a fixed budget).
        "schedule": "exponential",
        "warmup_steps": 0,
        "lr_min_ratio": 0.0,
        # "auto": bf16 autocast and channels_last on CUDA only; true/false force them.
        "amp": "auto",
        "channels_last": "auto",
        # A checkpoint (last.pt) every N optimizer steps, besides the one at each epoch end.
        "checkpoint_every_steps": 500,
        # Samples per epoch (None: the whole training set). Smaller: an epoch is a slice of
        # one shuffled pass, so consecutive epochs cover the data once per pass, and
        # validation, lr decay and best.pt come that much more often.
        "epoch_samples": None,
        "val_batch_size": 128,
        # Metric that picks best.pt ("auto": mae for full-pose validation, yaw for yaw-only).
        "select_metric": "auto",
        "threads": None,
        # True: deterministic kernels (bit-exact resume on GPU too, slower); False: cuDNN autotune.
        "deterministic": False,
        # Exponential moving average of the weights (and BatchNorm statistics), updated after
        # every optimizer step; 0 = off. When on, validation, monitors and best.pt use the
        # average (the raw weights stay in last.pt to train on). 0.999 averages ~1000 steps.
        "ema_decay": 0.0,
    },
}

CHECKPOINT_VERSION = 1

OPTIMIZERS = ("adam", "adamw")
SCHEDULES = ("exponential", "cosine")


def cosine_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """lr multiplier at optimizer step ``step`` (0-based) of ``total``: linear warm-up to 1 over
    ``warmup`` steps, then a half cosine down to ``min_ratio`` at the last step."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(total - warmup - 1, 1)
    u = min(max(step - warmup, 0) / span, 1.0)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * u))


class ConfigError(ValueError):
    """A configuration the user wrote is invalid (reported as one line by the CLI)."""


class TrainingInterrupted(Exception):
    """SIGTERM / SIGINT arrived: the step in flight was finished and ``last.pt`` written."""

    def __init__(self, signum: int, state: dict[str, Any], path: Path):
        super().__init__(f"interrupted by signal {signum} at epoch {state['epoch'] + 1} step "
                         f"{state['step_in_epoch']}; {path} saved: continue with --resume")
        self.signum = signum


# ----------------------------------------------------------------------------- configuration


def merge_config(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge; ``override`` wins. Unknown top-level sections are errors."""
    out = copy.deepcopy(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "aug":
            out[k] = merge_config(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_config(path: str | Path | None) -> dict[str, Any]:
    """Defaults merged with a YAML or JSON file (``None``: the defaults)."""
    if path is None:
        return copy.deepcopy(DEFAULTS)
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    text = p.read_text()
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as e:  # noqa: BLE001 - any parse failure is the user's file
        raise ConfigError(f"cannot parse {p}: {' '.join(str(e).split())}") from e
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping")
    unknown = set(data) - set(DEFAULTS)
    if unknown:
        raise ConfigError(f"{p}: unknown section(s) {sorted(unknown)}; expected {sorted(DEFAULTS)}")
    return merge_config(DEFAULTS, data)


def _leaf_paths(cfg: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in cfg.items():
        path = prefix + (k,)
        out.append(path)
        if isinstance(v, dict):
            out.extend(_leaf_paths(v, path))
    return out


def apply_overrides(cfg: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``["epochs=3", "model.backbone=tiny", "data.val={format: csv, root: v}"]`` -> new config.

    Values are parsed as YAML. A key without dots names the unique key of that name in any
    section (``epochs`` -> ``train.epochs``); a dotted key may create new entries.
    """
    import yaml

    cfg = copy.deepcopy(cfg)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not KEY=VALUE")
        key, text = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as e:
            raise ConfigError(f"override {item!r}: {' '.join(str(e).split())}") from e
        if "." in key:
            path = tuple(key.split("."))
        else:
            matches = [p for p in _leaf_paths(cfg) if p[-1] == key]
            if len(matches) != 1:
                where = "no" if not matches else "several"
                raise ConfigError(f"override {key!r}: {where} config key of that name; use "
                                  "section.key")
            path = matches[0]
        node = cfg
        for part in path[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[path[-1]] = value
    return cfg


def validate_config(cfg: dict[str, Any]) -> None:
    """Cheap checks with one-line messages, before anything heavy starts."""
    t, d = cfg["train"], cfg["data"]
    for k in ("epochs", "batch_size"):
        if not isinstance(t[k], int) or t[k] < 1:
            raise ConfigError(f"train.{k} must be a positive integer, got {t[k]!r}")
    es = t.get("epoch_samples")
    if es is not None and (not isinstance(es, int) or es < t["batch_size"]):
        raise ConfigError(f"train.epoch_samples must be null or an integer >= batch_size, "
                          f"got {es!r}")
    for k in ("lr", "lr_gamma"):
        if not isinstance(t[k], int | float) or t[k] <= 0:
            raise ConfigError(f"train.{k} must be a positive number, got {t[k]!r}")
    if t["optimizer"] not in OPTIMIZERS:
        raise ConfigError(f"train.optimizer must be one of {OPTIMIZERS}, got {t['optimizer']!r}")
    if t["schedule"] not in SCHEDULES:
        raise ConfigError(f"train.schedule must be one of {SCHEDULES}, got {t['schedule']!r}")
    if not isinstance(t["warmup_steps"], int) or t["warmup_steps"] < 0:
        raise ConfigError(f"train.warmup_steps must be an integer >= 0, "
                          f"got {t.get('warmup_steps')!r}")
    r = t["lr_min_ratio"]
    if not isinstance(r, int | float) or not 0 <= r <= 1:
        raise ConfigError(f"train.lr_min_ratio must be in [0, 1], got {r!r}")
    e = t.get("ema_decay")
    if not isinstance(e, int | float) or isinstance(e, bool) or not 0 <= e < 1:
        raise ConfigError(f"train.ema_decay must be in [0, 1), got {e!r}")
    if not isinstance(d["train"], list) or not d["train"]:
        raise ConfigError("data.train must list at least one {format, root} source")
    for src in d["train"] + ([d["val"]] if d["val"] else []):
        if not isinstance(src, dict) or "format" not in src or "root" not in src:
            raise ConfigError(f"a data source must be {{format, root}}, got {src!r}")
        if not Path(src["root"]).exists():
            raise ConfigError(f"data root not found: {src['root']}")
    monitor_sources(cfg)
    source, _ = select_spec(cfg)
    if source is not None and source != "val" and source not in \
            {m["name"] for m in d.get("monitor") or []}:
        raise ConfigError(f"data.select {d.get('select')!r}: no validation source named "
                          f"{source!r}")
    if source == "val" and not d["val"]:
        raise ConfigError(f"data.select {d.get('select')!r} needs data.val")


#: Keys of an epoch record that a monitor name may not shadow.
RESERVED_NAMES = frozenset({"epoch", "global_step", "lr", "loss", "val"})


def monitor_sources(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """``data.monitor`` checked: a list of ``{format, root, name[, limit], ...}``, unique names
    that do not shadow an epoch-record key. Raises :class:`ConfigError`."""
    mons = cfg["data"].get("monitor") or []
    if not isinstance(mons, list):
        raise ConfigError(f"data.monitor must be a list of sources, got {mons!r}")
    seen: set[str] = set()
    for m in mons:
        if not isinstance(m, dict) or not {"format", "root", "name"} <= set(m):
            raise ConfigError(f"a data.monitor source must be {{format, root, name}}, got {m!r}")
        name = m["name"]
        if not isinstance(name, str) or not name or "." in name or name in RESERVED_NAMES \
                or name.startswith("loss"):
            raise ConfigError(f"data.monitor name {name!r} is empty, has a dot or is reserved")
        if name in seen:
            raise ConfigError(f"data.monitor name {name!r} is used twice")
        seen.add(name)
        limit = m.get("limit")
        if limit is not None and (not isinstance(limit, int) or limit < 1):
            raise ConfigError(f"data.monitor {name}: limit must be a positive integer")
        if not Path(m["root"]).exists():
            raise ConfigError(f"data root not found: {m['root']}")
    return mons


def select_spec(cfg: dict[str, Any]) -> tuple[str | None, str | None]:
    """``data.select`` -> ``(source, metric)``; ``("val", None)`` = the val source with
    ``train.select_metric``; ``(None, None)`` when nothing selects (no val, "auto")."""
    sel = cfg["data"].get("select", "auto")
    if sel in ("auto", None):
        return ("val", None) if cfg["data"]["val"] else (None, None)
    if not isinstance(sel, str) or "." not in sel:
        raise ConfigError(f"data.select must be 'SOURCE.METRIC' (e.g. val.mae), got {sel!r}")
    source, metric = sel.rsplit(".", 1)
    return source, metric


# ----------------------------------------------------------------------------- RNG and files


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
    """``torch.save`` to a temporary file beside ``path``, then ``os.replace``: a kill mid-write
    leaves the previous checkpoint intact."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def write_text_atomic(path: str | Path, text: str) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- data order


class SkipSampler(Sampler[int]):
    """The indices of ``base`` at positions ``[skip, stop)``: resumes an epoch mid-way, and
    cuts one slice of a pass (``stop`` None: to the end)."""

    def __init__(self, base: Sampler[int], skip: int = 0, stop: int | None = None):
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


# ----------------------------------------------------------------------------- data building


def _resolve_bool(value: Any, on_cuda: bool) -> bool:
    if value == "auto" or value is None:
        return on_cuda
    return bool(value)


def read_source(src: dict[str, Any]) -> list:
    """``{format, root[, options]}`` -> ``PoseRecord`` list (``asgpose.datasets.read_dataset``).

    Extra keys of the source (``max_abs_deg``, ``margin``...) go to the reader; ``name`` and
    ``limit`` (of monitor sources) do not.
    """
    from asgpose.datasets import read_dataset

    options = {k: v for k, v in src.items() if k not in ("format", "root", "name", "limit")}
    try:
        return read_dataset(src["root"], src["format"], **options)
    except (OSError, ValueError, TypeError) as e:
        raise ConfigError(f"cannot read {src['format']} data at {src['root']}: "
                          f"{' '.join(str(e).split())}") from e


def augment_config(aug: dict[str, Any] | None):
    """``data.aug`` -> ``AugmentConfig`` (None: no augmentation)."""
    from asgpose.datasets.augment import AugmentConfig

    if aug is None or aug is False:
        return None
    if aug is True:
        aug = {}
    fields = AugmentConfig.__dataclass_fields__
    unknown = sorted(set(aug) - set(fields))
    if unknown:
        raise ConfigError(f"data.aug: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    return AugmentConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in aug.items()})


def build_train_dataset(cfg: dict[str, Any]) -> Dataset:
    """Training dataset of all ``data.train`` sources, augmented, at the model's input size."""
    from asgpose.datasets.torch_dataset import PoseDataset

    records = []
    for src in cfg["data"]["train"]:
        records.extend(read_source(src))
    if not records:
        raise ConfigError("the training sources hold no labelled image")
    if any(r.R is None for r in records):
        raise ConfigError("training needs full rotations; a source has yaw-only labels")
    return PoseDataset(records, size=int(cfg["model"]["input_size"]),
                       augment=augment_config(cfg["data"]["aug"]), seed=int(cfg["seed"]))


def _split_batch(batch: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch of the torch dataset -> ``(x (B,3,S,S), R (B,3,3))``."""
    if isinstance(batch, dict):
        return batch["image"], batch["R"]
    return batch[0], batch[1]


# ----------------------------------------------------------------------------- training


def _is_main() -> bool:
    return not dist.is_initialized() or dist.get_rank() == 0


def _setup_distributed() -> tuple[int, int, torch.device]:
    """torchrun sets WORLD_SIZE / RANK / LOCAL_RANK; one process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
    rank = dist.get_rank() if dist.is_initialized() else 0
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    return rank, world, device


def select_metric(cfg: dict[str, Any], metrics: dict[str, Any]) -> str:
    name = cfg["train"]["select_metric"]
    if name != "auto":
        return name
    return "mae" if metrics.get("mae") is not None else "yaw"


class WeightEma:
    """Exponential moving average of a model's state (parameters and buffers).

    ``update`` after each optimizer step: ``avg = d * avg + (1 - d) * current`` for floating
    tensors, with ``d = min(decay, (1 + n) / (10 + n))`` at update ``n`` so the first steps
    (random weights) wash out fast; integer buffers (BatchNorm's batch counter) are copied.
    ``module`` is a frozen copy holding the average, ready to evaluate or save.
    """

    def __init__(self, model: nn.Module, decay: float):
        import copy

        self.decay = float(decay)
        self.updates = 0
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))
        self.updates += 1
        current = model.state_dict()
        for k, avg in self.module.state_dict().items():
            v = current[k].detach()
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(v.to(avg.dtype), alpha=1.0 - d)
            else:
                avg.copy_(v)

    def state_dict(self) -> dict[str, Any]:
        return {"updates": self.updates, "state_dict": self.module.state_dict()}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.updates = int(sd["updates"])
        self.module.load_state_dict(sd["state_dict"])


def _checkpoint(model: nn.Module, optimizer, scheduler, cfg, state: dict[str, Any],
                ema: WeightEma | None = None) -> dict:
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


def train(cfg: dict[str, Any], out_dir: str | Path, resume: bool = False,
          progress: bool = True, stop_at_step: int | None = None,
          resume_overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Train per ``cfg`` into ``out_dir`` (``last.pt``, ``best.pt``, ``metrics.jsonl``,
    ``config.json``). Returns the final training state (epoch, global_step, history, best).

    ``resume``: continue from ``out_dir/last.pt`` exactly where it stopped, with the run's own
    config (``cfg`` is ignored) plus ``resume_overrides`` (e.g. ``["epochs=60"]`` to extend a
    finished run; changing anything else makes the result differ from an uninterrupted run).
    ``stop_at_step``: stop after that many optimizer steps overall (simulates a kill; tests).
    """
    from asgpose.models import create_model

    out = Path(out_dir)
    last_path, best_path, log_path = out / "last.pt", out / "best.pt", out / "metrics.jsonl"
    ckpt = None
    if resume:
        if not last_path.is_file():
            raise ConfigError(f"--resume: no checkpoint at {last_path}")
        try:
            ckpt = torch.load(last_path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - a truncated or foreign file
            raise ConfigError(f"--resume: {last_path} is not readable: {e}") from e
        if not isinstance(ckpt, dict) or "train_config" not in ckpt:
            raise ConfigError(f"--resume: {last_path} is not a training checkpoint")
        # The run goes on with the configuration it started with; keys added to DEFAULTS since
        # take their defaults, which keep the old behaviour (Adam, exponential schedule).
        cfg = apply_overrides(merge_config(DEFAULTS, ckpt["train_config"]), resume_overrides)
    elif last_path.exists():
        raise ConfigError(f"{out} already holds a run (last.pt); pass --resume or another --out")
    validate_config(cfg)
    t = cfg["train"]
    if t.get("threads"):
        torch.set_num_threads(int(t["threads"]))
    rank, world, device = _setup_distributed()
    on_cuda = device.type == "cuda"
    if t.get("deterministic"):
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    elif on_cuda:
        torch.backends.cudnn.benchmark = True
    amp = _resolve_bool(t["amp"], on_cuda)
    channels_last = _resolve_bool(t["channels_last"], on_cuda)

    seed = int(cfg["seed"])
    seed_everything(seed + rank)
    model_cfg = dict(cfg["model"])
    if ckpt is not None:
        # The weights come from the checkpoint; the ImageNet file may be gone by now.
        model_cfg["pretrained"] = None
    try:
        model = create_model(model_cfg.pop("name"), **model_cfg)
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise ConfigError(f"model: {' '.join(str(e).split())}") from e
    model.to(device)
    if channels_last:
        model.to(memory_format=torch.channels_last)
    opt_cls = torch.optim.AdamW if t["optimizer"] == "adamw" else torch.optim.Adam
    optimizer = opt_cls(model.parameters(), lr=float(t["lr"]),
                        weight_decay=float(t["weight_decay"]))

    state: dict[str, Any] = {"epoch": 0, "step_in_epoch": 0, "global_step": 0,
                             "loss_sum": {}, "history": [], "best": None}
    if ckpt is not None:
        model.load_state_dict(ckpt["state_dict"])
    ema = WeightEma(model, float(t["ema_decay"])) if t["ema_decay"] else None
    if ckpt is not None:
        if ema is not None and "ema" in ckpt:
            ema.load_state_dict(ckpt["ema"])
        optimizer.load_state_dict(ckpt["optimizer"])
        state = {k: ckpt[k] for k in state}
        restore_rng(ckpt["rng"])
        if rank != 0:
            # Each rank had its own stream; the checkpoint is rank 0's. Re-derive the others.
            seed_everything(seed + rank + 7919 * state["global_step"])

    if _is_main():
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "config.json", json.dumps(cfg, indent=2) + "\n")
        # The log is rebuilt from the checkpoint: lines of epochs after it are redone.
        write_text_atomic(log_path, "".join(json.dumps(h) + "\n" for h in state["history"]))

    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if on_cuda else None)

    train_ds = EpochSeeded(build_train_dataset(cfg), seed)
    batch = int(t["batch_size"])
    base_sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True,
                                      seed=seed, drop_last=True)
    per_rank = len(base_sampler)
    if t.get("epoch_samples"):
        per_rank = min(per_rank, int(t["epoch_samples"]) // world)
    steps_per_epoch = per_rank // batch
    if steps_per_epoch == 0:
        raise ConfigError(f"fewer training images per process ({per_rank}) than "
                          f"train.batch_size ({batch})")
    # Epochs per pass over the data: epoch e is slice e % k of the order of pass e // k.
    epochs_per_pass = max(len(base_sampler) // (steps_per_epoch * batch), 1)
    epoch_len = steps_per_epoch * batch
    per_step = t["schedule"] == "cosine"
    if per_step:
        total_steps = steps_per_epoch * int(t["epochs"])
        warmup, min_ratio = int(t["warmup_steps"]), float(t["lr_min_ratio"])
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda i: cosine_factor(i, total_steps, warmup, min_ratio))
    else:
        scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=float(t["lr_gamma"]))
    if ckpt is not None:
        scheduler.load_state_dict(ckpt["scheduler"])
        # Building a scheduler applies its step-0 lr; the checkpoint's lr is the one to go on.
        for group, lr in zip(optimizer.param_groups, scheduler.get_last_lr(), strict=True):
            group["lr"] = lr
    # Validation sources by name: "val" (data.val) and the data.monitor ones.
    evals: dict[str, list] = {}
    if cfg["data"]["val"]:
        evals["val"] = read_source(cfg["data"]["val"])
        if cfg["data"].get("val_limit"):
            evals["val"] = evals["val"][: int(cfg["data"]["val_limit"])]
    for m in monitor_sources(cfg):
        recs = read_source(m)
        evals[m["name"]] = recs[: int(m["limit"])] if m.get("limit") else recs
    sel_source, sel_metric = select_spec(cfg)
    if sel_source is None and _is_main() and progress:
        print("note: no data.val: best.pt is not written (last.pt only)", flush=True)

    every = int(t["checkpoint_every_steps"] or 0)
    workers = int(cfg["data"]["num_workers"])

    run_sum: dict[str, torch.Tensor] = {}

    def fold_sums() -> None:
        """Move the device-side loss sums into ``state`` (plain floats, checkpointable)."""
        for k, v in run_sum.items():
            state["loss_sum"][k] = state["loss_sum"].get(k, 0.0) + float(v)
        run_sum.clear()

    def save_last() -> None:
        if _is_main():
            save_atomic(_checkpoint(model, optimizer, scheduler, cfg, state, ema), last_path)

    # A session kill (SIGTERM) or Ctrl-C finishes the step in flight and checkpoints it.
    caught: list[int] = []
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            handlers[sig] = signal.signal(sig, lambda signum, _frame: caught.append(signum))
    try:
        while state["epoch"] < int(t["epochs"]):
            epoch = state["epoch"]
            train_ds.set_epoch(epoch)
            base_sampler.set_epoch(epoch // epochs_per_pass)
            lo = (epoch % epochs_per_pass) * epoch_len
            sampler = SkipSampler(base_sampler, lo + state["step_in_epoch"] * batch,
                                  lo + epoch_len)
            loader_gen = torch.Generator().manual_seed(sample_seed(seed, epoch, 2**31 - 1))
            loader = DataLoader(train_ds, batch_size=batch, sampler=sampler, drop_last=True,
                                num_workers=workers, pin_memory=on_cuda, generator=loader_gen,
                                persistent_workers=False)
            net.train()
            bar = None
            if progress and _is_main():
                from tqdm import tqdm

                bar = tqdm(total=steps_per_epoch, initial=state["step_in_epoch"],
                           desc=f"epoch {epoch + 1}/{t['epochs']}", dynamic_ncols=True)
            for b in loader:
                x, R = _split_batch(b)
                x = x.to(device, non_blocking=True)
                if channels_last:
                    x = x.contiguous(memory_format=torch.channels_last)
                R = R.to(device, non_blocking=True).float()
                with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
                    outputs = net(x)
                # The loss (softmax, KL, normalisations) runs in float32.
                outputs = {k: v.float() for k, v in outputs.items()}
                losses = model.loss(outputs, R)
                optimizer.zero_grad(set_to_none=True)
                losses["total"].backward()
                optimizer.step()
                if ema is not None:
                    ema.update(model)
                if per_step:
                    scheduler.step()
                # Summed on the device: no host sync per step.
                for k, v in losses.items():
                    run_sum[k] = run_sum[k] + v.detach() if k in run_sum else v.detach().clone()
                state["step_in_epoch"] += 1
                state["global_step"] += 1
                if bar is not None:
                    bar.update(1)
                    if state["step_in_epoch"] % 10 == 1:
                        bar.set_postfix(loss=f"{float(losses['total'].detach()):.4f}")
                if every and state["global_step"] % every == 0:
                    fold_sums()
                    save_last()
                if caught:
                    if bar is not None:
                        bar.close()
                    fold_sums()
                    save_last()
                    raise TrainingInterrupted(caught[0], state, last_path)
                if stop_at_step is not None and state["global_step"] >= stop_at_step:
                    if bar is not None:
                        bar.close()
                    return state
            if bar is not None:
                bar.close()

            fold_sums()
            n = max(state["step_in_epoch"], 1)
            # The lr of the epoch's last step (a per-step schedule has moved on already).
            lr_now = (scheduler.base_lrs[0] * cosine_factor(state["global_step"] - 1, total_steps,
                                                            warmup, min_ratio)
                      if per_step else optimizer.param_groups[0]["lr"])
            record: dict[str, Any] = {"epoch": epoch + 1, "global_step": state["global_step"],
                                      "lr": lr_now}
            record.update({f"loss_{k}" if k != "total" else "loss": v / n
                           for k, v in state["loss_sum"].items()})
            if not per_step:
                scheduler.step()
            improved = False
            if evals and _is_main():
                from asgpose.evaluate import TorchPredictor, evaluate_records

                predictor = TorchPredictor(model if ema is None else ema.module, device=device)
                for src_name, recs in evals.items():
                    metrics = evaluate_records(predictor, recs,
                                               batch_size=int(t["val_batch_size"]),
                                               progress=False)
                    record[src_name] = {k: v for k, v in metrics.items() if k != "crop"}
                if sel_source is not None:
                    metrics = record[sel_source]
                    name = sel_metric or select_metric(cfg, metrics)
                    value = metrics.get(name)
                    if isinstance(value, int | float) and math.isfinite(value):
                        best = state["best"]
                        improved = best is None or value < best["value"]
                        if improved:
                            state["best"] = {"metric": name, "value": float(value),
                                             "epoch": epoch + 1, "source": sel_source}
            state["history"].append(record)
            state["epoch"] = epoch + 1
            state["step_in_epoch"] = 0
            state["loss_sum"] = {}
            if _is_main():
                if improved:
                    weights = model if ema is None else ema.module
                    save_atomic({"version": CHECKPOINT_VERSION, "model_config": dict(model.config),
                                 "state_dict": weights.state_dict(), "epoch": epoch + 1,
                                 "val": record.get("val"), "best": state["best"],
                                 **{n: record[n] for n in evals if n != "val"}}, best_path)
                save_last()
                with open(log_path, "a") as f:
                    f.write(json.dumps(record) + "\n")
                # The one-line epoch summary is printed with or without the bar: headless
                # runs read it from their log.
                v = record.get("val", {})
                shown = {k: round(v[k], 3) for k in ("mae", "yaw", "maev")
                         if isinstance(v.get(k), float)}
                for n in evals:
                    if n != "val":
                        shown[n] = {k: round(record[n][k], 3) for k in ("mae", "yaw")
                                    if isinstance(record[n].get(k), float)}
                print(f"epoch {epoch + 1}: loss {record['loss']:.4f}"
                      + (f" val {shown}" if shown else ""), flush=True)
            if dist.is_initialized():
                dist.barrier()
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    if dist.is_initialized():
        dist.destroy_process_group()
    return state
