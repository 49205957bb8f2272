"""Training-step throughput of ASG-LDL backbones on this CPU: forward + loss + backward + AdamW.

    python scripts/bench_train_step.py [--threads 2] [--batch 64] [--steps 6]
        [--cases resnet18:128,resnet18_half:128] [--precision bf16] [--rounds 3]

Random input and random rotations; channels-last; fp32 and bf16 autocast. The model is the
project's (``create_model("asg", ...)``), heads and loss included. Prints images/s per
(backbone, input size, precision). Run it on an otherwise idle machine: it measures the CPU,
and other jobs share it. This machine's speed also drifts by a factor of 3 or more over
tens of minutes for no visible reason (docs/EXPERIMENTS.md, "Session 8"), so ``--rounds N``
runs the cases N times interleaved and prints the median per case, and a ratio between two
cases is only read from one invocation.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from asgpose.models import BACKBONES, create_model

CASES = [("resnet18", 128), ("resnet18", 96), ("resnet18_half", 128), ("resnet18_half", 96),
         ("mobilenetv3_small", 128)]


def random_rotations(n: int) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(n, 3, 3))
    return q * torch.det(q).sign()[:, None, None]


def bench(backbone: str, size: int, amp: bool, batch: int, steps: int) -> float:
    torch.manual_seed(0)
    model = create_model("asg", backbone=backbone, input_size=size).train()
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.05)
    x = torch.randn(batch, 3, size, size).contiguous(memory_format=torch.channels_last)
    R = random_rotations(batch)
    t0 = 0.0
    for i in range(steps + 2):  # two warm-up steps
        if i == 2:
            t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = model(x)
        loss = model.loss({k: v.float() for k, v in out.items()}, R)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--cases", type=parse_cases, default=CASES,
                    help="comma-separated BACKBONE:SIZE (default: the five above)")
    ap.add_argument("--precision", choices=["both", "fp32", "bf16"], default="both")
    ap.add_argument("--rounds", type=int, default=1,
                    help="interleaved repeats of all cases; the median is printed")
    args = ap.parse_args()
    if args.rounds < 1 or args.steps < 1:
        ap.error("--rounds and --steps must be at least 1")
    torch.set_num_threads(args.threads)
    precisions = {"both": [False, True], "fp32": [False], "bf16": [True]}[args.precision]
    speeds: dict[tuple[str, int, bool], list[float]] = {}
    for _ in range(args.rounds):
        for backbone, size in args.cases:
            for amp in precisions:
                speeds.setdefault((backbone, size, amp), []).append(
                    bench(backbone, size, amp, args.batch, args.steps))
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, "
          f"median of {args.rounds} interleaved round(s)")
    print("| backbone | input | fp32 img/s | bf16 autocast img/s | parameters |")
    print("|---|---|---|---|---|")
    for backbone, size in args.cases:
        n = sum(p.numel() for p in create_model("asg", backbone=backbone).parameters())
        cells = [f"{statistics.median(speeds[(backbone, size, amp)]):.0f}"
                 if (backbone, size, amp) in speeds else "-" for amp in (False, True)]
        print(f"| {backbone} | {size} | {cells[0]} | {cells[1]} | {n / 1e6:.2f} M |")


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
