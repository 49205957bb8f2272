"""The training loop: Adam(W), exponential or cosine lr, autocast, DDP, exact resume.

Its parts live elsewhere, one job each: the configuration (:mod:`asgpose.config`), the sample
order and per-sample seeds (:mod:`asgpose.sampling`), checkpoints and RNG states
(:mod:`asgpose.checkpoint`), the weight average (:mod:`asgpose.ema`), the precision chosen for
the CPU (:mod:`asgpose.precision`). This module joins them: where batches come from, one
optimizer step, and the epoch loop with validation, ``best.pt`` and ``metrics.jsonl``.

Two batch pipelines feed the same step (``data.pipeline``):

* ``batch`` (:class:`PackedBatches`): whole-image crops (the renders) packed once into a uint8
  memory map, gathered and augmented per batch in torch in this process;
* ``sample`` (:class:`SampleBatches`): a ``DataLoader`` over any dataset format, decoded and
  augmented per sample in numpy / OpenCV, optionally in worker processes.

Both draw the same sample order (``DistributedSampler`` sliced by :class:`SkipSampler`), so a
resumed epoch continues where it stopped. Multi-GPU:
``torchrun --nproc_per_node=N -m asgpose.cli train --config CFG``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from asgpose import precision as precision_mod
from asgpose.checkpoint import (
    CHECKPOINT_VERSION,
    read_training_checkpoint,
    restore_rng,
    save_atomic,
    seed_everything,
    training_checkpoint,
)
from asgpose.config import (
    DEFAULTS,
    Config,
    ConfigError,
    apply_overrides,
    augment_config,
    merge_config,
    monitor_sources,
    parse,
    select_metric,
    select_spec,
)
from asgpose.ema import WeightEma
from asgpose.sampling import EpochSeeded, SkipSampler, sample_seed

#: Training images whose statistics rebuild a warm start's BatchNorms (init_bn_calibration).
CALIBRATION_IMAGES = 256


def cosine_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """lr multiplier at optimizer step ``step`` (0-based) of ``total``: linear warm-up to 1 over
    ``warmup`` steps, then a half cosine down to ``min_ratio`` at the last step."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(total - warmup - 1, 1)
    u = min(max(step - warmup, 0) / span, 1.0)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * u))


class TrainingInterrupted(Exception):
    """SIGTERM / SIGINT arrived: the step in flight was finished and ``last.pt`` written."""

    def __init__(self, signum: int, state: dict[str, Any], path: Path):
        super().__init__(f"interrupted by signal {signum} at epoch {state['epoch'] + 1} step "
                         f"{state['step_in_epoch']}; {path} saved: continue with --resume")
        self.signum = signum


# ----------------------------------------------------------------------------- data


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


def train_records(cfg: Config) -> list:
    """Every ``data.train`` source's records, concatenated; full rotations required."""
    records = []
    for src in cfg.data.train:
        records.extend(read_source(src))
    if not records:
        raise ConfigError("the training sources hold no labelled image")
    if any(r.R is None for r in records):
        raise ConfigError("training needs full rotations; a source has yaw-only labels")
    return records


def build_train_dataset(cfg: Config | dict[str, Any], records: list | None = None) -> Dataset:
    """The per-sample training dataset: all ``data.train`` sources, augmented, at the model's
    input size (the ``sample`` pipeline)."""
    from asgpose.datasets.torch_dataset import PoseDataset

    cfg = cfg if isinstance(cfg, Config) else parse(cfg)
    return PoseDataset(train_records(cfg) if records is None else records,
                       size=int(cfg.model["input_size"]),
                       augment=augment_config(cfg.data.aug), seed=int(cfg.seed))


def _split_batch(batch: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch of the torch dataset -> ``(x (B,3,S,S), R (B,3,3))``."""
    if isinstance(batch, dict):
        return batch["image"], batch["R"]
    return batch[0], batch[1]


class SampleBatches:
    """``(x, R)`` batches from a per-sample ``Dataset`` through a ``DataLoader``."""

    name = "sample"

    def __init__(self, dataset: Dataset, seed: int, batch: int, workers: int, pin: bool):
        self.dataset = EpochSeeded(dataset, seed)
        self.seed, self.batch, self.workers, self.pin = seed, batch, workers, pin

    def __len__(self) -> int:
        return len(self.dataset)

    def calibration_input(self, n: int, seed: int) -> torch.Tensor:
        """``(n, 3, S, S)`` augmented inputs of ``n`` images drawn with ``seed``."""
        from torch.utils.data import default_collate

        idx = np.random.default_rng(seed).choice(len(self), min(n, len(self)), replace=False)
        return _split_batch(default_collate([self.dataset[int(i)] for i in idx]))[0]

    def epoch(self, epoch: int, indices: SkipSampler, first_step: int
              ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        self.dataset.set_epoch(epoch)
        gen = torch.Generator().manual_seed(sample_seed(self.seed, epoch, 2**31 - 1))
        loader = DataLoader(self.dataset, batch_size=self.batch, sampler=indices,
                            drop_last=True, num_workers=self.workers, pin_memory=self.pin,
                            generator=gen, persistent_workers=False)
        for b in loader:
            yield _split_batch(b)


class PackedBatches:
    """``(x, R)`` batches gathered from a :class:`~asgpose.datasets.packed.PackedImages` and
    augmented per batch (:func:`~asgpose.datasets.batch_augment.augment_batch`), seeded by
    the batch's place in the run: ``(seed, epoch, rank, step)``."""

    name = "batch"

    def __init__(self, pack, size: int, aug, seed: int, batch: int, rank: int = 0,
                 points: bool = False):
        self.pack, self.size, self.aug = pack, int(size), aug
        self.seed, self.batch, self.rank = int(seed), int(batch), int(rank)
        #: Also yield the face points (a landmark head's targets): ``(x, R, points)``.
        self.points = bool(points)

    def __len__(self) -> int:
        return len(self.pack)

    def calibration_input(self, n: int, seed: int) -> torch.Tensor:
        """``(n, 3, S, S)`` augmented inputs of ``n`` images drawn with ``seed``."""
        idx = np.random.default_rng(seed).choice(len(self), min(n, len(self)), replace=False)
        return self.make(0, 0, sorted(int(i) for i in idx))[0]

    def make(self, epoch: int, step: int, indices: Sequence[int]
             ) -> tuple[torch.Tensor, ...]:
        """Batch ``step`` of ``epoch``: a pure function of its indices and its place."""
        from asgpose.datasets.batch_augment import augment_batch, batch_seed
        from asgpose.face_points import AFLW21_FLIP

        imgs, R = self.pack.gather(indices)
        g = torch.Generator().manual_seed(batch_seed(self.seed, epoch, self.rank, step))
        if not self.points:
            return augment_batch(torch.from_numpy(imgs), torch.from_numpy(R), self.size,
                                 self.aug, g)
        pts = torch.from_numpy(self.pack.gather_points(indices))
        return augment_batch(torch.from_numpy(imgs), torch.from_numpy(R), self.size, self.aug,
                             g, points=pts, flip_perm=AFLW21_FLIP)

    def epoch(self, epoch: int, indices: SkipSampler, first_step: int
              ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        order = list(indices)
        chunks = [order[lo:lo + self.batch]
                  for lo in range(0, len(order) - self.batch + 1, self.batch)]
        # Made here, between steps: a thread making the next batch during the step ran the
        # loop at 71 % of the pure step rate against 95 % without (docs/EXPERIMENTS.md).
        for k, idx in enumerate(chunks):
            yield self.make(epoch, first_step + k, idx)


def pack_folder(cfg: Config) -> Path:
    """Where the ``batch`` pipeline keeps its pack: ``data.pack_dir``, else ``packed/`` inside
    the first training source's folder."""
    if cfg.data.pack_dir:
        return Path(cfg.data.pack_dir)
    root = Path(cfg.data.train[0]["root"])
    return (root if root.is_dir() else root.parent / f"{root.stem}_") / "packed"


def build_batches(cfg: Config, rank: int = 0, world: int = 1, pin: bool = False,
                  progress: bool = False):
    """The batch source that ``data.pipeline`` asks for ("auto": packed when the records can
    be packed). Rank 0 packs; the other ranks wait, then open the pack."""
    from asgpose.datasets import packed
    from asgpose.face_points import AFLW21_NAMES

    mode = cfg.data.pipeline
    records = train_records(cfg)
    batch = int(cfg.train.batch_size)
    n_points = int(cfg.model.get("landmarks", 0) or 0)
    if n_points:
        # The flip re-orders the points by AFLW21_FLIP, so only the renders' 21 points fit.
        if n_points != len(AFLW21_NAMES):
            raise ConfigError(f"model.landmarks: {n_points}; the renders' face points are "
                              f"{len(AFLW21_NAMES)}")
        missing = sum(r.points is None for r in records)
        if missing:
            raise ConfigError(f"model.landmarks needs face points, and {missing} of "
                              f"{len(records)} training images have none (renders from "
                              "before points.npy: render them again)")
        if any(r.points.shape[0] != n_points for r in records):
            raise ConfigError(f"model.landmarks: the face points are not {n_points} per image")
        if mode == "sample":
            raise ConfigError("model.landmarks needs data.pipeline batch or auto (the "
                              "per-sample pipeline does not carry face points)")
    if mode in ("auto", "batch"):
        try:
            packed.check_packable(records)
        except packed.NotPackable as e:
            if mode == "batch":
                raise ConfigError(f"data.pipeline batch: {e}") from e
            mode = "sample"
    if mode == "sample":
        if n_points:
            raise ConfigError("model.landmarks needs packable renders (data.pipeline batch)")
        return SampleBatches(build_train_dataset(cfg, records), int(cfg.seed), batch,
                             int(cfg.data.num_workers), pin)
    folder = pack_folder(cfg)
    if rank == 0:
        bar = None
        fp = packed.fingerprint(records)
        if progress and not packed.pack_is_current(folder, fp):
            from tqdm import tqdm

            bar = tqdm(total=len(records), desc=f"pack {folder}", unit="img", dynamic_ncols=True)
        try:
            pack = packed.pack_records(records, folder, threads=max(torch.get_num_threads(), 1),
                                       progress=bar.update if bar else None)
        except OSError as e:
            raise ConfigError(f"cannot write the packed images to {folder}: {e.strerror or e}"
                              "; set data.pack_dir to a writable folder") from e
        finally:
            if bar is not None:
                bar.close()
    if dist.is_initialized():
        dist.barrier()
    if rank != 0:
        pack = packed.open_pack(folder)
    return PackedBatches(pack, int(cfg.model["input_size"]), augment_config(cfg.data.aug),
                         int(cfg.seed), batch, rank, points=bool(n_points))


# ----------------------------------------------------------------------------- one step


class TrainStep:
    """One optimizer step: autocast forward, float32 loss, backward, step, EMA, per-step lr.

    The benchmark (``scripts/bench_train_step.py``) times this same object on random tensors
    and on real batches.
    """

    def __init__(self, model: nn.Module, net: nn.Module, optimizer, device: torch.device,
                 prec: precision_mod.Precision, ema: WeightEma | None = None,
                 scheduler=None):
        self.model, self.net, self.optimizer = model, net, optimizer
        self.device, self.precision, self.ema, self.scheduler = device, prec, ema, scheduler

    def __call__(self, x: torch.Tensor, R: torch.Tensor, points: torch.Tensor | None = None
                 ) -> dict[str, torch.Tensor]:
        x = x.to(self.device, non_blocking=True)
        if self.precision.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        R = R.to(self.device, non_blocking=True).float()
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16,
                            enabled=self.precision.bf16):
            outputs = self.net(x)
        # The loss (softmax, KL, normalisations) runs in float32.
        outputs = {k: v.float() for k, v in outputs.items()}
        if points is None:
            losses = self.model.loss(outputs, R)
        else:
            losses = self.model.loss(outputs, R, points.to(self.device, non_blocking=True))
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update(self.model)
        if self.scheduler is not None:
            self.scheduler.step()
        return losses


def build_model(cfg: Config, device: torch.device, prec: precision_mod.Precision,
                from_checkpoint: bool = False) -> nn.Module:
    """The config's model on ``device``, in the memory format ``prec`` asks for."""
    from asgpose.models import create_model

    model_cfg = dict(cfg.model)
    if from_checkpoint:
        # The weights come from the checkpoint; the ImageNet file may be gone by now.
        model_cfg["pretrained"] = None
    try:
        model = create_model(model_cfg.pop("name"), **model_cfg)
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise ConfigError(f"model: {' '.join(str(e).split())}") from e
    model.to(device)
    if prec.channels_last:
        model.to(memory_format=torch.channels_last)
    return model


def warm_start(model: nn.Module, path: str | Path) -> None:
    """Load ``train.init_from``'s weights into ``model``: an exported ``.onnx`` (BatchNorm
    folded, see asgpose.models.onnx_weights) or a ``.pt`` checkpoint. ConfigError when the
    architecture differs."""
    from asgpose.models.onnx_weights import OnnxWeightsError, load_onnx_weights

    path = Path(path)
    try:
        if path.suffix.lower() == ".onnx":
            load_onnx_weights(model, path)
        else:
            sd = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
            model.load_state_dict(sd)
    except OnnxWeightsError as e:
        raise ConfigError(f"train.init_from: {e}") from e
    except (OSError, KeyError, RuntimeError, TypeError) as e:
        raise ConfigError(f"train.init_from: {path} does not fit the model: "
                          f"{' '.join(str(e).split())[:300]}") from e


def build_optimizer(cfg: Config, model: nn.Module) -> torch.optim.Optimizer:
    t = cfg.train
    opt_cls = torch.optim.AdamW if t.optimizer == "adamw" else torch.optim.Adam
    return opt_cls(model.parameters(), lr=float(t.lr), weight_decay=float(t.weight_decay))


# ----------------------------------------------------------------------------- distributed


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


def _duration(seconds: float) -> str:
    s = int(max(seconds, 0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# ----------------------------------------------------------------------------- the loop


def train(cfg: dict[str, Any] | Config, out_dir: str | Path, resume: bool = False,
          progress: bool = True, stop_at_step: int | None = None,
          resume_overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Train per ``cfg`` into ``out_dir`` (``last.pt``, ``best.pt``, ``metrics.jsonl``,
    ``config.json``). Returns the final training state (epoch, global_step, history, best).

    ``resume``: continue from ``out_dir/last.pt`` exactly where it stopped, with the run's own
    config (``cfg`` is ignored) plus ``resume_overrides`` (e.g. ``["epochs=60"]`` to extend a
    finished run; changing anything else makes the result differ from an uninterrupted run).
    ``stop_at_step``: stop after that many optimizer steps overall (simulates a kill; tests).
    """
    out = Path(out_dir)
    last_path, best_path, log_path = out / "last.pt", out / "best.pt", out / "metrics.jsonl"
    ckpt = None
    if resume:
        ckpt = read_training_checkpoint(last_path)
        # The run goes on with the configuration it started with; keys added to DEFAULTS since
        # take their defaults, which keep the old behaviour (Adam, exponential schedule).
        cfg = apply_overrides(merge_config(DEFAULTS, ckpt["train_config"]), resume_overrides)
    elif last_path.exists():
        raise ConfigError(f"{out} already holds a run (last.pt); pass --resume or another --out")
    c = parse(cfg)
    cfg_dict = c.to_dict()
    t = c.train
    if t.threads:
        torch.set_num_threads(int(t.threads))
    rank, world, device = _setup_distributed()
    on_cuda = device.type == "cuda"
    if t.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    elif on_cuda:
        torch.backends.cudnn.benchmark = True
    # Decided afresh on every start and resume: a resumed run may be on another CPU.
    prec = precision_mod.choose(t.amp, t.channels_last, device.type)

    seed = int(c.seed)
    seed_everything(seed + rank)
    model = build_model(c, device, prec, from_checkpoint=ckpt is not None)
    optimizer = build_optimizer(c, model)

    state: dict[str, Any] = {"epoch": 0, "step_in_epoch": 0, "global_step": 0,
                             "loss_sum": {}, "history": [], "best": None}
    if ckpt is not None:
        model.load_state_dict(ckpt["state_dict"])
    elif t.init_from:
        warm_start(model, t.init_from)
        if _is_main():
            import hashlib

            digest = hashlib.sha256(Path(t.init_from).read_bytes()).hexdigest()
            print(f"warm start: weights of {t.init_from} (sha256 {digest})", flush=True)
    ema = WeightEma(model, float(t.ema_decay)) if t.ema_decay else None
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
        from asgpose.atomic import write_text_atomic

        write_text_atomic(out / "config.json", json.dumps(cfg_dict, indent=2) + "\n")
        # The log is rebuilt from the checkpoint: lines of epochs after it are redone.
        write_text_atomic(log_path, "".join(json.dumps(h) + "\n" for h in state["history"]))

    batches = build_batches(c, rank, world, pin=on_cuda, progress=progress and _is_main())
    if (ckpt is None and t.init_from and t.init_bn_calibration
            and Path(t.init_from).suffix.lower() == ".onnx"):
        from asgpose.models.onnx_weights import calibrate_batchnorm

        x_cal = batches.calibration_input(CALIBRATION_IMAGES, seed)
        n_bn = calibrate_batchnorm(model, x_cal.to(device).float())
        if ema is not None:  # the average starts from the calibrated weights
            ema = WeightEma(model, float(t.ema_decay))
        if _is_main():
            print(f"warm start: {n_bn} BatchNorms calibrated on {len(x_cal)} training images",
                  flush=True)

    # After the calibration: DDP makes every rank start from rank 0's weights and buffers.
    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if on_cuda else None)

    batch = int(t.batch_size)
    base_sampler = DistributedSampler(range(len(batches)), num_replicas=world, rank=rank,
                                      shuffle=True, seed=seed, drop_last=True)
    per_rank = len(base_sampler)
    if t.epoch_samples:
        per_rank = min(per_rank, int(t.epoch_samples) // world)
    steps_per_epoch = per_rank // batch
    if steps_per_epoch == 0:
        raise ConfigError(f"fewer training images per process ({per_rank}) than "
                          f"train.batch_size ({batch})")
    # Epochs per pass over the data: epoch e is slice e % k of the order of pass e // k.
    epochs_per_pass = max(len(base_sampler) // (steps_per_epoch * batch), 1)
    epoch_len = steps_per_epoch * batch
    per_step = t.schedule == "cosine"
    total_steps = steps_per_epoch * int(t.epochs)
    warmup, min_ratio = int(t.warmup_steps), float(t.lr_min_ratio)
    if per_step:
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda i: cosine_factor(i, total_steps, warmup, min_ratio))
    else:
        scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=float(t.lr_gamma))
    if ckpt is not None:
        scheduler.load_state_dict(ckpt["scheduler"])
        # Building a scheduler applies its step-0 lr; the checkpoint's lr is the one to go on.
        for group, lr in zip(optimizer.param_groups, scheduler.get_last_lr(), strict=True):
            group["lr"] = lr
    step_fn = TrainStep(model, net, optimizer, device, prec, ema,
                        scheduler if per_step else None)

    # Validation sources by name: "val" (data.val) and the data.monitor ones.
    evals: dict[str, list] = {}
    if c.data.val:
        evals["val"] = read_source(c.data.val)
        if c.data.val_limit:
            evals["val"] = evals["val"][: int(c.data.val_limit)]
    for m in monitor_sources(c):
        recs = read_source(m)
        evals[m["name"]] = recs[: int(m["limit"])] if m.get("limit") else recs
    sel_source, sel_metric = select_spec(c)
    if _is_main():
        # Printed with or without the bar, as the epoch lines: headless runs read their log.
        print(f"precision: {prec.name}{' channels-last' if prec.channels_last else ''} "
              f"({prec.reason}); pipeline: {batches.name}; {torch.get_num_threads()} threads",
              flush=True)
        if sel_source is None and progress:
            print("note: no data.val: best.pt is not written (last.pt only)", flush=True)

    every = int(t.checkpoint_every_steps or 0)
    run_sum: dict[str, torch.Tensor] = {}

    def fold_sums() -> None:
        """Move the device-side loss sums into ``state`` (plain floats, checkpointable)."""
        for k, v in run_sum.items():
            state["loss_sum"][k] = state["loss_sum"].get(k, 0.0) + float(v)
        run_sum.clear()

    def save_last() -> None:
        if _is_main():
            save_atomic(training_checkpoint(model, optimizer, scheduler, cfg_dict, state, ema),
                        last_path)

    # Images per second of this process's training steps (all epochs so far): the ETA's rate.
    rate = {"steps": 0, "seconds": 0.0}
    # A session kill (SIGTERM) or Ctrl-C finishes the step in flight and checkpoints it.
    caught: list[int] = []
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            handlers[sig] = signal.signal(sig, lambda signum, _frame: caught.append(signum))
    try:
        while state["epoch"] < int(t.epochs):
            epoch = state["epoch"]
            base_sampler.set_epoch(epoch // epochs_per_pass)
            lo = (epoch % epochs_per_pass) * epoch_len
            first_step = state["step_in_epoch"]
            sampler = SkipSampler(base_sampler, lo + first_step * batch, lo + epoch_len)
            net.train()
            bar = None
            if progress and _is_main():
                from tqdm import tqdm

                bar = tqdm(total=steps_per_epoch, initial=first_step, unit="step",
                           desc=f"epoch {epoch + 1}/{t.epochs}", dynamic_ncols=True)
            t_epoch = time.perf_counter()
            for batch_data in batches.epoch(epoch, sampler, first_step):
                losses = step_fn(*batch_data)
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
            train_s = time.perf_counter() - t_epoch
            done = state["step_in_epoch"] - first_step
            rate["steps"] += done
            rate["seconds"] += train_s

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
                    metrics = evaluate_records(predictor, recs, batch_size=int(t.val_batch_size),
                                               progress=False)
                    record[src_name] = {k: v for k, v in metrics.items() if k != "crop"}
                if sel_source is not None:
                    metrics = record[sel_source]
                    name = sel_metric or select_metric(c, metrics)
                    value = metrics.get(name)
                    if isinstance(value, int | float) and math.isfinite(value):
                        best = state["best"]
                        improved = best is None or value < best["value"]
                        if improved:
                            state["best"] = {"metric": name, "value": float(value),
                                             "epoch": epoch + 1, "source": sel_source}
            # Timing of this process's part of the epoch (a resumed epoch: the part after the
            # resume). Training steps alone, and the whole epoch with validation.
            record["train_img_s"] = done * batch * world / train_s if train_s > 0 else None
            record["wall_s"] = time.perf_counter() - t_epoch
            record["precision"] = prec.name
            state["history"].append(record)
            state["epoch"] = epoch + 1
            state["step_in_epoch"] = 0
            state["loss_sum"] = {}
            if _is_main():
                if improved:
                    from asgpose.models import save_checkpoint

                    save_checkpoint(best_path, model if ema is None else ema.module,
                                    version=CHECKPOINT_VERSION, epoch=epoch + 1,
                                    val=record.get("val"), best=state["best"],
                                    **{n: record[n] for n in evals if n != "val"})
                save_last()
                with open(log_path, "a") as f:
                    f.write(json.dumps(record) + "\n")
                # The one-line epoch summary is printed with or without the bar: headless
                # runs read it from their log.
                print(epoch_line(record, evals, rate, total_steps - state["global_step"],
                                 int(t.epochs), record["wall_s"] - train_s), flush=True)
            if dist.is_initialized():
                dist.barrier()
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
    if dist.is_initialized():
        dist.destroy_process_group()
    return state


def epoch_line(record: dict[str, Any], evals: dict, rate: dict, steps_left: int,
               epochs: int, val_s: float) -> str:
    """``epoch 3/30: loss 1.2345 val {...} | 612 img/s, 78 s, ETA 0:35:10``."""
    v = record.get("val", {})
    shown: dict[str, Any] = {k: round(v[k], 3) for k in ("mae", "yaw", "maev")
                             if isinstance(v.get(k), float)}
    for n in evals:
        if n != "val":
            shown[n] = {k: round(record[n][k], 3) for k in ("mae", "yaw")
                        if isinstance(record[n].get(k), float)}
            peer = record[n].get("peer")
            if peer and peer.get("n"):
                shown[n]["pitch-peer"] = round(peer["pitch_median"], 2)
    line = f"epoch {record['epoch']}/{epochs}: loss {record['loss']:.4f}"
    if shown:
        line += f" val {shown}"
    if record.get("train_img_s"):
        per_step = rate["seconds"] / max(rate["steps"], 1)
        remaining = steps_left * per_step + max(val_s, 0.0) * (epochs - record["epoch"])
        line += (f" | {record['train_img_s']:.0f} img/s ({record['precision']}), epoch "
                 f"{record['wall_s']:.0f} s, ETA {_duration(remaining)}")
    return line


def run_status(run_dir: str | Path) -> str:
    """One line on how far a run is, from its ``config.json`` and ``metrics.jsonl``: epoch,
    training img/s, ETA at that rate, last validation (``scripts/train_default.sh status``)."""
    run = Path(run_dir)
    try:
        cfg = json.loads((run / "config.json").read_text())
        recs = [json.loads(s) for s in (run / "metrics.jsonl").read_text().splitlines() if s]
    except (OSError, ValueError):
        return f"{run}: no run yet"
    epochs = int(cfg["train"]["epochs"])
    if not recs:
        return f"{run}: epoch 0/{epochs} (the first epoch is running)"
    last = recs[-1]
    line = f"{run}: epoch {last['epoch']}/{epochs}"
    timed = [r for r in recs if r.get("wall_s")]
    if timed:
        per_epoch = sum(r["wall_s"] for r in timed[-3:]) / len(timed[-3:])
        line += (f", {last.get('train_img_s') or 0:.0f} img/s ({last.get('precision', '?')}), "
                 f"ETA {_duration(per_epoch * (epochs - last['epoch']))}")
    for name in ("val", *(k for k in last if isinstance(last[k], dict) and k != "val")):
        v = last.get(name)
        if isinstance(v, dict):
            shown = {k: round(v[k], 2) for k in ("mae", "yaw", "maev") if
                     isinstance(v.get(k), float)}
            line += f"; {name} {shown}"
    return line
