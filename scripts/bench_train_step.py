"""Training throughput on this CPU: the pure step against the training loop, interleaved.

    python scripts/bench_train_step.py [--data RENDERS] [--cases resnet18_half:128,resnet18:128]
        [--precision auto|fp32|bf16|both] [--pipeline batch|sample|both] [--threads 2[,1]]
        [--batch 64[,32,128]] [--compile off|on|both] [--no-channels-last] [--steps 8]
        [--rounds 3] [--config configs/default_cpu.yaml]

For each case (backbone, input size) and precision, each round times

* ``pure``: the trainer's own step (``asgpose.train.TrainStep``: autocast forward, loss,
  backward, AdamW, EMA) on one random batch reused, i.e. the network alone;
* ``pure real`` (with ``--data`` and ``--pure-real``): the same, on the loop's first real batch
  reused: what the network costs on real pixels and labels, without the batch source's work
  (the step's speed can depend on the values: denormals, the loss's branches);
* ``loop PIPELINE`` (with ``--data``, a folder of ``asgpose synth`` renders): the same step fed
  by the trainer's batch source (``asgpose.train.build_batches``) on those renders with the
  config's augmentation: ``batch`` = packed uint8 memory map + per-batch torch augmentation
  (the default), ``sample`` = the per-sample DataLoader path with ``data.num_workers``.

``--flush-denormal`` runs every case with ``torch.set_flush_denormal(True)`` (denormal floats
as zero, where the CPU supports it). ``--threads``, ``--batch`` and ``--compile``
(``torch.compile``, inductor) take several values: every combination is a case, to compare
compute options in one run. The cases run
interleaved, ``--rounds`` times, and the median is printed with the loop's
share of the pure rate: on a machine whose speed drifts, a ratio is only read from one
invocation. Run it on an otherwise idle machine. The first line names the CPU.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from asgpose import config as cfgs
from asgpose import precision as precision_mod
from asgpose.models import BACKBONES

REPO = Path(__file__).resolve().parents[1]
CASES = [("resnet18_half", 128), ("resnet18", 128)]


def random_rotations(n: int, g: torch.Generator) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(n, 3, 3, generator=g))
    return q * torch.det(q).sign()[:, None, None]


def make_step(cfg: cfgs.Config, prec: precision_mod.Precision, compiled: bool = False):
    from asgpose.ema import WeightEma
    from asgpose.train import TrainStep, build_model, build_optimizer

    torch.manual_seed(0)
    model = build_model(cfg, torch.device("cpu"), prec).train()
    ema = WeightEma(model, cfg.train.ema_decay) if cfg.train.ema_decay else None
    net = torch.compile(model) if compiled else model
    return TrainStep(model, net, build_optimizer(cfg, model), torch.device("cpu"), prec, ema)


def time_steps(step, batches, steps: int, batch: int) -> float:
    """img/s over ``steps`` steps after two warm-up steps; the batches' own cost included."""
    t0 = 0.0
    for i, (x, R) in enumerate(batches):
        if i == 2:
            t0 = time.perf_counter()
        step(x, R)
        if i == steps + 1:
            return steps * batch / (time.perf_counter() - t0)
    raise SystemExit(f"error: the data gave fewer than {steps + 2} batches; render more or "
                     "pass a smaller --steps")


def pure_batches(cfg: cfgs.Config):
    g = torch.Generator().manual_seed(0)
    b, s = cfg.train.batch_size, int(cfg.model["input_size"])
    x, R = torch.randn(b, 3, s, s, generator=g), random_rotations(b, g)
    while True:
        yield x, R


def reused(batches):
    """The first batch of ``batches``, forever."""
    x, R = next(iter(batches))
    while True:
        yield x, R


def loop_batches(cfg: cfgs.Config, epoch: int):
    from torch.utils.data import DistributedSampler

    from asgpose.sampling import SkipSampler
    from asgpose.train import build_batches

    src = build_batches(cfg, progress=True)
    base = DistributedSampler(range(len(src)), num_replicas=1, rank=0, shuffle=True,
                              seed=cfg.seed, drop_last=True)
    base.set_epoch(epoch)
    return src.name, src.epoch(epoch, SkipSampler(base), 0)


def case_config(base: dict, backbone: str, size: int, bf16: bool, batch: int, cl: bool,
                args) -> cfgs.Config:
    over = [f"model.backbone={backbone}", f"model.input_size={size}",
            f"train.batch_size={batch}", f"train.amp={str(bf16).lower()}",
            f"train.channels_last={str(cl).lower()}", "data.val=null", "data.monitor=[]",
            "data.select=auto"]
    if args.data:
        over.append(f"data.train=[{{format: csv, root: '{args.data}'}}]")
    else:
        over.append(f"data.train=[{{format: csv, root: '{REPO}'}}]")
    return cfgs.parse(cfgs.apply_overrides(base, over), check_paths=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, help="asgpose synth renders for the loop cases")
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "default_cpu.yaml",
                    help="recipe whose augmentation, optimizer and EMA are used")
    ap.add_argument("--threads", type=int_list, default=[2], help="comma-separated")
    ap.add_argument("--batch", type=int_list, default=[64], help="comma-separated")
    ap.add_argument("--compile", choices=["off", "on", "both"], default="off",
                    help="torch.compile the network (inductor)")
    ap.add_argument("--no-channels-last", action="store_true",
                    help="bf16 cases without channels-last (default: with, as amp auto)")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--cases", type=parse_cases, default=CASES,
                    help="comma-separated BACKBONE:SIZE (default: resnet18_half:128,resnet18:128)")
    ap.add_argument("--precision", choices=["auto", "both", "fp32", "bf16"], default="both",
                    help="auto: what train.amp auto picks on this CPU")
    ap.add_argument("--pipeline", choices=["batch", "sample", "both"], default="batch")
    ap.add_argument("--pure-real", action="store_true",
                    help="also time the pure step on one real batch reused (needs --data)")
    ap.add_argument("--flush-denormal", action="store_true",
                    help="torch.set_flush_denormal(True) for every case")
    ap.add_argument("--rounds", type=int, default=1,
                    help="interleaved repeats of all cases; the median is printed")
    args = ap.parse_args()
    if args.rounds < 1 or args.steps < 1 or min(args.batch) < 1 or min(args.threads) < 1:
        ap.error("--rounds, --steps, --batch and --threads must be at least 1")
    if args.data is not None and not args.data.is_dir():
        ap.error(f"--data {args.data}: not a folder")
    try:
        base = cfgs.load_config(args.config)
    except cfgs.ConfigError as e:
        ap.error(str(e))
    auto = precision_mod.choose("auto", "auto", "cpu")
    precisions = {"both": [False, True], "fp32": [False], "bf16": [True],
                  "auto": [auto.bf16]}[args.precision]
    pipelines = {"both": ["batch", "sample"]}.get(args.pipeline, [args.pipeline])
    if args.pure_real and not args.data:
        ap.error("--pure-real needs --data")
    if args.flush_denormal and not torch.set_flush_denormal(True):
        ap.error("--flush-denormal: this CPU does not support it")
    kinds = ["pure"] + (["pure real"] if args.pure_real else []) \
        + ([f"loop {p}" for p in pipelines] if args.data else [])

    compiles = {"off": [False], "on": [True], "both": [False, True]}[args.compile]
    variants = [(bb, size, bf16, th, b, comp) for bb, size in args.cases for bf16 in precisions
                for th in args.threads for b in args.batch for comp in compiles]
    speeds: dict[tuple, list[float]] = {}
    for r in range(args.rounds):
        for v in variants:
            backbone, size, bf16, threads, batch, compiled = v
            torch.set_num_threads(threads)
            cl = bf16 and not args.no_channels_last
            cfg = case_config(base, backbone, size, bf16, batch, cl, args)
            prec = precision_mod.choose(bf16, cl, "cpu")
            for kind in kinds:
                step = make_step(cfg, prec, compiled)
                if kind == "pure":
                    batches = pure_batches(cfg)
                elif kind == "pure real":
                    batches = reused(loop_batches(cfg, epoch=r)[1])
                else:
                    c = cfgs.parse(cfgs.apply_overrides(
                        cfg.to_dict(), [f"data.pipeline={kind.split()[1]}"]))
                    _, batches = loop_batches(c, epoch=r)
                ips = time_steps(step, batches, args.steps, batch)
                speeds.setdefault((*v, kind), []).append(ips)
                print(f"round {r + 1}: {label(v)} {kind}: {ips:.1f} img/s", file=sys.stderr,
                      flush=True)

    print(f"CPU: {cpu_name()}; torch {torch.__version__}, {args.steps} steps, median of "
          f"{args.rounds} interleaved round(s); amp auto here: {auto.name} ({auto.reason})"
          + ("; denormals flushed" if args.flush_denormal else ""))
    print("| case | " + " | ".join(f"{k} img/s" for k in kinds)
          + "".join(f" | {k} / pure" for k in kinds[1:]) + " |")
    print("|---" * (2 * len(kinds)) + "|")
    for v in variants:
        med = {k: statistics.median(speeds[(*v, k)]) for k in kinds}
        cells = [f"{med[k]:.0f}" for k in kinds]
        cells += [f"{100 * med[k] / med['pure']:.0f} %" for k in kinds[1:]]
        print(f"| {label(v)} | " + " | ".join(cells) + " |")


def label(v: tuple) -> str:
    backbone, size, bf16, threads, batch, compiled = v
    return (f"{backbone}:{size} {'bf16' if bf16 else 'fp32'}, {threads} thr, batch {batch}"
            + (", compiled" if compiled else ""))


def int_list(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of "
                                         "integers") from None


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def parse_cases(text: str) -> list[tuple[str, int]]:
    out = []
    for item in text.split(","):
        name, _, size = item.strip().partition(":")
        if not name or not size.isdigit():
            raise argparse.ArgumentTypeError(f"{item!r} is not BACKBONE:SIZE")
        if name not in BACKBONES:
            raise argparse.ArgumentTypeError(f"unknown backbone {name!r}; expected one of "
                                             f"{sorted(BACKBONES)}")
        out.append((name, int(size)))
    return out


if __name__ == "__main__":
    main()
