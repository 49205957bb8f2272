"""Training-step throughput of ASG-LDL backbones on this CPU: forward + loss + backward + AdamW.

    python scripts/bench_train_step.py [--threads 2] [--batch 64] [--steps 6]

Random input and random rotations; channels-last; fp32 and bf16 autocast. The model is the
project's (``create_model("asg", ...)``), heads and loss included. Prints images/s per
(backbone, input size, precision). Run it on an otherwise idle machine: it measures the CPU,
and other jobs share it.
"""

from __future__ import annotations

import argparse
import time

import torch

from asgpose.models import create_model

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
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}")
    print("| backbone | input | fp32 img/s | bf16 autocast img/s | parameters |")
    print("|---|---|---|---|---|")
    for backbone, size in CASES:
        n = sum(p.numel() for p in create_model("asg", backbone=backbone).parameters())
        fp32 = bench(backbone, size, False, args.batch, args.steps)
        bf16 = bench(backbone, size, True, args.batch, args.steps)
        print(f"| {backbone} | {size} | {fp32:.0f} | {bf16:.0f} | {n / 1e6:.2f} M |", flush=True)


if __name__ == "__main__":
    main()
