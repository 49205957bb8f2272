"""The training configuration: a typed schema, its defaults, files and ``--set`` overrides.

A configuration is data (YAML / JSON under ``configs/``). On disk and in checkpoints it is a
plain nested dict; :func:`parse` turns one into a :class:`Config` of typed sections after
checking every key and value, so the trainer reads ``cfg.train.epochs``, never a string key.

Sections: ``seed``; ``model`` (the factory's keyword arguments, free-form: ``name`` picks the
model, the rest is its config); ``data`` (:class:`DataConfig`); ``train`` (:class:`TrainConfig`).
Merging recurses into sections only; a value that is itself a mapping (``data.aug``,
``data.val``) is replaced whole, so a file that sets ``aug: {flip: true}`` gets exactly that.

The paper's recipe (ECCV 2022 ASG-LDL) is the default: Adam, lr 1e-4, batch 64, 50 epochs,
lr x0.95 per epoch, 224 px.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asgpose.errors import UserError

OPTIMIZERS = ("adam", "adamw")
SCHEDULES = ("exponential", "cosine")
#: ``data.pipeline``: "batch" = packed uint8 renders read by memory map and augmented per
#: batch in torch (asgpose.datasets.packed); "sample" = the per-sample DataLoader path, which
#: reads any dataset format; "auto" = "batch" when every training source can be packed.
PIPELINES = ("auto", "batch", "sample")
#: Keys of an epoch record that a monitor name may not shadow.
RESERVED_NAMES = frozenset({"epoch", "global_step", "lr", "loss", "val", "wall_s",
                            "train_img_s", "precision"})


class ConfigError(UserError):
    """A configuration the user wrote is invalid (reported as one line by the CLI)."""


@dataclass(frozen=True)
class DataConfig:
    #: List of ``{format, root[, reader options]}``, concatenated.
    train: list = field(default_factory=list)
    #: One ``{format, root}`` chosen by the user (a validation split, never the test set).
    val: dict | None = None
    #: asgpose.datasets.augment.AugmentConfig fields; {} = its defaults, None = none.
    aug: dict | None = field(default_factory=dict)
    #: DataLoader worker processes of the "sample" pipeline.
    num_workers: int = 4
    #: Cap on validation images (None = all): validation runs every epoch.
    val_limit: int | None = None
    #: Extra validation sources evaluated every epoch and logged under their name:
    #: ``[{format, root, name[, limit][, reader options]}]``. They never train.
    monitor: list = field(default_factory=list)
    #: "SOURCE.METRIC" that picks best.pt, e.g. "val.mae" or "aflw-yaw.yaw" (lower is
    #: better); "auto": the val source with train.select_metric.
    select: str | None = "auto"
    pipeline: str = "auto"
    #: Where the "batch" pipeline keeps its packed copy of a source (None: ``ROOT/packed``).
    pack_dir: str | None = None


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 50
    batch_size: int = 64
    lr: float = 1.0e-4
    weight_decay: float = 0.0
    lr_gamma: float = 0.95
    #: "adam" (the paper) or "adamw" (decoupled weight decay).
    optimizer: str = "adam"
    #: "exponential": lr x lr_gamma after every epoch (the paper). "cosine": per optimizer
    #: step, linear warm-up over warmup_steps, then a cosine from lr to lr * lr_min_ratio at
    #: the last step of the last epoch.
    schedule: str = "exponential"
    warmup_steps: int = 0
    lr_min_ratio: float = 0.0
    #: "auto": bf16 autocast where the device runs bf16 natively (CUDA; a CPU with AMX or
    #: AVX512-BF16), fp32 elsewhere, re-decided on every start and resume
    #: (asgpose.precision); true / false force it.
    amp: bool | str = "auto"
    #: "auto": channels-last memory format where bf16 autocast runs; true / false force it.
    channels_last: bool | str = "auto"
    #: A checkpoint (last.pt) every N optimizer steps, besides the one at each epoch end.
    checkpoint_every_steps: int = 500
    #: Samples per epoch (None: the whole training set). Smaller: an epoch is a slice of one
    #: shuffled pass, so validation, lr decay and best.pt come that much more often.
    epoch_samples: int | None = None
    val_batch_size: int = 128
    #: Metric that picks best.pt ("auto": mae for full-pose validation, yaw for yaw-only).
    select_metric: str = "auto"
    threads: int | None = None
    #: True: deterministic kernels (bit-exact resume on GPU too, slower).
    deterministic: bool = False
    #: Exponential moving average of the weights (asgpose.ema); 0 = off. When on,
    #: validation, monitors and best.pt use the average.
    ema_decay: float = 0.0
    #: Warm start (a new run only): the weights of an exported ``.onnx`` file (read back from
    #: its initializers, asgpose.models.onnx_weights) or of a ``.pt`` checkpoint, for the
    #: same architecture as ``model``. None: from scratch (or ``model.pretrained``).
    init_from: str | None = None
    #: With an ``.onnx`` ``init_from``: rebuild its folded BatchNorms from a batch of training
    #: images (asgpose.models.onnx_weights.calibrate_batchnorm), so that training starts from
    #: the file's function instead of renormalising it. False: as recipes up to v12 ran.
    init_bn_calibration: bool = False


@dataclass(frozen=True)
class Config:
    seed: int = 0
    model: dict = field(default_factory=lambda: {
        "name": "asg", "backbone": "resnet18", "input_size": 224, "pretrained": None})
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_SECTIONS = {"data": DataConfig, "train": TrainConfig}
#: The defaults as a plain dict (what config files are merged onto).
DEFAULTS: dict[str, Any] = Config().to_dict()


def merge_config(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Merge ``override`` onto ``base``: sections (``model``, ``data``, ``train``) key by key,
    every other value replaced whole."""
    out = copy.deepcopy(base)
    for k, v in override.items():
        if k in ("model", *_SECTIONS) and isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **copy.deepcopy(v)}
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


def _key_paths(cfg: dict[str, Any]) -> list[tuple[str, ...]]:
    """``(section, key)`` and top-level ``(key,)`` paths a bare ``--set`` name may mean."""
    out: list[tuple[str, ...]] = []
    for k, v in cfg.items():
        out.append((k,))
        if k in ("model", *_SECTIONS) and isinstance(v, dict):
            out.extend((k, sub) for sub in v)
    return out


def apply_overrides(cfg: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``["epochs=3", "model.backbone=tiny", "data.val={format: csv, root: v}"]`` -> new dict.

    Values are parsed as YAML. A key without dots names the unique key of that name in any
    section (``epochs`` -> ``train.epochs``); a dotted key may create new entries (checked
    later by :func:`parse`).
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
            matches = [p for p in _key_paths(cfg) if p[-1] == key]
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


def _section(cls: type, name: str, values: Any) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"{name} must be a mapping, got {values!r}")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ConfigError(f"{name}: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    return cls(**{k: v for k, v in values.items() if k in fields})


def parse(cfg: dict[str, Any] | Config, check_paths: bool = True) -> Config:
    """A config dict (defaults merged in) -> checked :class:`Config`. Raises
    :class:`ConfigError` with a one-line message. ``check_paths``: data roots must exist."""
    if isinstance(cfg, Config):
        cfg = cfg.to_dict()
    cfg = merge_config(DEFAULTS, cfg)
    unknown = set(cfg) - set(DEFAULTS)
    if unknown:
        raise ConfigError(f"unknown section(s) {sorted(unknown)}; expected {sorted(DEFAULTS)}")
    if not isinstance(cfg["model"], dict) or not cfg["model"].get("name"):
        raise ConfigError(f"model must be a mapping with a name, got {cfg['model']!r}")
    if isinstance(cfg["seed"], bool) or not isinstance(cfg["seed"], int):
        raise ConfigError(f"seed must be an integer, got {cfg['seed']!r}")
    c = Config(seed=cfg["seed"], model=dict(cfg["model"]),
               data=_section(DataConfig, "data", cfg["data"]),
               train=_section(TrainConfig, "train", cfg["train"]))
    _check_train(c.train)
    _check_data(c, check_paths)
    return c


def _positive_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 1


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_train(t: TrainConfig) -> None:
    for k in ("epochs", "batch_size", "val_batch_size"):
        if not _positive_int(getattr(t, k)):
            raise ConfigError(f"train.{k} must be a positive integer, got {getattr(t, k)!r}")
    es = t.epoch_samples
    if es is not None and (not _positive_int(es) or es < t.batch_size):
        raise ConfigError(f"train.epoch_samples must be null or an integer >= batch_size, "
                          f"got {es!r}")
    for k in ("lr", "lr_gamma"):
        if not _number(getattr(t, k)) or getattr(t, k) <= 0:
            raise ConfigError(f"train.{k} must be a positive number, got {getattr(t, k)!r}")
    if not _number(t.weight_decay) or t.weight_decay < 0:
        raise ConfigError(f"train.weight_decay must be a number >= 0, got {t.weight_decay!r}")
    if t.optimizer not in OPTIMIZERS:
        raise ConfigError(f"train.optimizer must be one of {OPTIMIZERS}, got {t.optimizer!r}")
    if t.schedule not in SCHEDULES:
        raise ConfigError(f"train.schedule must be one of {SCHEDULES}, got {t.schedule!r}")
    if not isinstance(t.warmup_steps, int) or isinstance(t.warmup_steps, bool) \
            or t.warmup_steps < 0:
        raise ConfigError(f"train.warmup_steps must be an integer >= 0, got {t.warmup_steps!r}")
    if not _number(t.lr_min_ratio) or not 0 <= t.lr_min_ratio <= 1:
        raise ConfigError(f"train.lr_min_ratio must be in [0, 1], got {t.lr_min_ratio!r}")
    if not _number(t.ema_decay) or not 0 <= t.ema_decay < 1:
        raise ConfigError(f"train.ema_decay must be in [0, 1), got {t.ema_decay!r}")
    for k in ("amp", "channels_last"):
        v = getattr(t, k)
        if not (isinstance(v, bool) or v == "auto" or v is None):
            raise ConfigError(f"train.{k} must be true, false or auto, got {v!r}")
    if t.threads is not None and not _positive_int(t.threads):
        raise ConfigError(f"train.threads must be null or a positive integer, got {t.threads!r}")
    if not isinstance(t.init_bn_calibration, bool):
        raise ConfigError("train.init_bn_calibration must be true or false, got "
                          f"{t.init_bn_calibration!r}")
    if t.init_from is not None and not isinstance(t.init_from, str):
        raise ConfigError(f"train.init_from must be a path or null, got {t.init_from!r}")
    every = t.checkpoint_every_steps
    if every is not None and (not isinstance(every, int) or isinstance(every, bool) or every < 0):
        raise ConfigError(f"train.checkpoint_every_steps must be an integer >= 0, got {every!r}")


def _check_data(c: Config, check_paths: bool) -> None:
    d = c.data
    if not isinstance(d.train, list) or not d.train:
        raise ConfigError("data.train must list at least one {format, root} source")
    for src in d.train + ([d.val] if d.val else []):
        if not isinstance(src, dict) or "format" not in src or "root" not in src:
            raise ConfigError(f"a data source must be {{format, root}}, got {src!r}")
        if check_paths and not Path(src["root"]).exists():
            raise ConfigError(f"data root not found: {src['root']}")
    if d.pipeline not in PIPELINES:
        raise ConfigError(f"data.pipeline must be one of {PIPELINES}, got {d.pipeline!r}")
    if not isinstance(d.num_workers, int) or isinstance(d.num_workers, bool) \
            or d.num_workers < 0:
        raise ConfigError(f"data.num_workers must be an integer >= 0, got {d.num_workers!r}")
    if d.val_limit is not None and not _positive_int(d.val_limit):
        raise ConfigError(f"data.val_limit must be null or a positive integer, "
                          f"got {d.val_limit!r}")
    if d.aug not in (None, False, True) and not isinstance(d.aug, dict):
        raise ConfigError(f"data.aug must be a mapping, true or null, got {d.aug!r}")
    if check_paths and c.train.init_from and not Path(c.train.init_from).is_file():
        raise ConfigError(f"train.init_from: no file {c.train.init_from}")
    monitor_sources(c, check_paths)
    source, _ = select_spec(c)
    if source is not None and source != "val" and source not in \
            {m["name"] for m in d.monitor or []}:
        raise ConfigError(f"data.select {d.select!r}: no validation source named {source!r}")
    if source == "val" and not d.val:
        raise ConfigError(f"data.select {d.select!r} needs data.val")


def validate_config(cfg: dict[str, Any] | Config) -> None:
    """Cheap checks with one-line messages, before anything heavy starts."""
    parse(cfg)


def monitor_sources(cfg: Config, check_paths: bool = True) -> list[dict[str, Any]]:
    """``data.monitor`` checked: a list of ``{format, root, name[, limit], ...}``, unique names
    that do not shadow an epoch-record key. Raises :class:`ConfigError`."""
    mons = cfg.data.monitor or []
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
        if limit is not None and not _positive_int(limit):
            raise ConfigError(f"data.monitor {name}: limit must be a positive integer")
        if check_paths and not Path(m["root"]).exists():
            raise ConfigError(f"data root not found: {m['root']}")
    return mons


def select_spec(cfg: Config | dict[str, Any]) -> tuple[str | None, str | None]:
    """``data.select`` -> ``(source, metric)``; ``("val", None)`` = the val source with
    ``train.select_metric``; ``(None, None)`` when nothing selects (no val, "auto")."""
    if isinstance(cfg, dict):
        sel, val = cfg["data"].get("select", "auto"), cfg["data"]["val"]
    else:
        sel, val = cfg.data.select, cfg.data.val
    if sel in ("auto", None):
        return ("val", None) if val else (None, None)
    if not isinstance(sel, str) or "." not in sel:
        raise ConfigError(f"data.select must be 'SOURCE.METRIC' (e.g. val.mae), got {sel!r}")
    source, metric = sel.rsplit(".", 1)
    return source, metric


def select_metric(cfg: Config, metrics: dict[str, Any]) -> str:
    """The metric ``train.select_metric`` names ("auto": mae when present, else yaw)."""
    name = cfg.train.select_metric
    if name != "auto":
        return name
    return "mae" if metrics.get("mae") is not None else "yaw"


def augment_config(aug: dict[str, Any] | bool | None):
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
