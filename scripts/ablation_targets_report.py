"""Helpers of scripts/ablation_targets.sh: the ASG parameters a run predicts, and the table.

    ablation_targets_report.py params RUN/last.pt --data VAL [--limit 500] --out RUN/params.json
    ablation_targets_report.py table OUT asg official sg asg_fixed     (markdown on stdout)

``params``: the ``(lam, eta)`` the model predicts on the first ``limit`` validation crops
(no augmentation), per head and overall (mean, median, min, max, fraction negative), and the
normalised entropy of the training target those values give at the true pose.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from asgpose import asg, crop, preprocess
from asgpose.datasets import read_dataset
from asgpose.datasets.records import load_image
from asgpose.models import load_checkpoint

HEADS = ("left", "down", "front")


def _stats(a: np.ndarray) -> dict[str, float]:
    return {"mean": float(a.mean()), "median": float(np.median(a)), "min": float(a.min()),
            "max": float(a.max()), "frac_negative": float((a < 0).mean())}


def _crop(image: np.ndarray, box: np.ndarray | None, size: int) -> np.ndarray:
    """The evaluation crop: the record's box, else the whole image (the csv crops)."""
    if box is None:
        box = np.array([0.0, 0.0, image.shape[1], image.shape[0]])
    return crop.crop(image, box, size)


def params(ckpt: Path, data: Path, limit: int, batch: int = 64) -> dict:
    torch.set_num_threads(1)
    model, _ = load_checkpoint(ckpt)
    size = int(model.config["input_size"])
    recs = read_dataset(data, "csv")[:limit]
    asgs, ents = [], []
    with torch.no_grad():
        for i in range(0, len(recs), batch):
            part = recs[i:i + batch]
            x = preprocess.to_input(np.stack([_crop(load_image(r), r.box, size)
                                              for r in part]))
            out = model(torch.from_numpy(np.ascontiguousarray(x, np.float32)))
            R = torch.from_numpy(np.stack([r.R for r in part])).float()
            log_t = asg.target_log_probs(model.lattice, R, out["asg"], model.target,
                                         model.config["temperature"])
            asgs.append(out["asg"].numpy())
            ents.append(asg.normalised_entropy(log_t).numpy())
    p = np.concatenate(asgs)  # (N, 3, 2)
    e = np.concatenate(ents)  # (N, 3)
    res: dict = {"checkpoint": str(ckpt), "n": len(recs), "target": model.target,
                 "adaptive": model.adaptive, "lam": _stats(p[..., 0]), "eta": _stats(p[..., 1]),
                 "target_entropy": float(e.mean())}
    res["heads"] = {h: {"lam": _stats(p[:, k, 0]), "eta": _stats(p[:, k, 1]),
                        "target_entropy": float(e[:, k].mean())} for k, h in enumerate(HEADS)}
    return res


def _f(x, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def table(out: Path, variants: list[str]) -> str:
    lines = ["| variant | target | adaptive | MAE | pitch | yaw | roll | MAEV | "
             "mean lam | mean eta | lam<0 | target entropy | train s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        run = out / v
        if not (run / "eval.json").is_file():
            lines.append(f"| {v} | (not run) |||||||||||")
            continue
        ev = json.loads((run / "eval.json").read_text())
        pa = json.loads((run / "params.json").read_text())
        secs = (run / "train_seconds").read_text().strip() \
            if (run / "train_seconds").is_file() else "-"
        lines.append(
            f"| {v} | {pa['target']} | {pa['adaptive']} | {_f(ev['mae'])} | {_f(ev['pitch'])} | "
            f"{_f(ev['yaw'])} | {_f(ev['roll'])} | {_f(ev['maev'])} | {_f(pa['lam']['mean'])} | "
            f"{_f(pa['eta']['mean'])} | {_f(pa['lam']['frac_negative'])} | "
            f"{_f(pa['target_entropy'], 3)} | {secs} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("params")
    a.add_argument("checkpoint", type=Path)
    a.add_argument("--data", type=Path, required=True)
    a.add_argument("--limit", type=int, default=500)
    a.add_argument("--out", type=Path, required=True)
    b = sub.add_parser("table")
    b.add_argument("out", type=Path)
    b.add_argument("variants", nargs="+")
    args = ap.parse_args()
    if args.cmd == "params":
        res = params(args.checkpoint, args.data, args.limit)
        tmp = args.out.with_name(f".{args.out.name}.tmp")
        tmp.write_text(json.dumps(res, indent=2) + "\n")
        tmp.replace(args.out)
        print(json.dumps({k: res[k] for k in ("lam", "eta", "target_entropy")}))
    else:
        print(table(args.out, args.variants), end="")


if __name__ == "__main__":
    main()
