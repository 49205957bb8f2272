"""Helpers of experiments/ablation_targets.sh: the ASG parameters a run predicts, and the table.

    ablation_targets_report.py params RUN/last.pt --data VAL [--limit 500] --out RUN/params.json
    ablation_targets_report.py table OUT asg official sg asg_fixed     (markdown on stdout)

``params``: the ``(lam, eta)`` the model predicts on the first ``limit`` validation crops
(no augmentation), per head and overall (mean, median, min, max, fraction negative), the
normalised entropy of the training target those values give at the true pose, the normalised
entropy of the predicted distributions and the mean length of their expected vectors.

``table``: one row per variant from ``eval.json`` and ``params.json``; with ``per_image.csv``
of the first variant and of a row, the paired difference of the per-image MAE (mean of the
three Euler errors) to the first variant, with a 95 % bootstrap interval over images, and
the Spearman correlation of the runtime's ``confidence`` (mean column norm) with that error
(negative: low confidence flags large errors).
"""

from __future__ import annotations

import argparse
import csv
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
    asgs, ents, pents, norms = [], [], [], []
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
            pents.append(asg.normalised_entropy(torch.log_softmax(out["logits"], -1)).numpy())
            norms.append(out["matrix"].norm(dim=-2).numpy())
    p = np.concatenate(asgs)  # (N, 3, 2)
    e = np.concatenate(ents)  # (N, 3)
    res: dict = {"checkpoint": str(ckpt), "n": len(recs), "target": model.target,
                 "adaptive": model.adaptive, "lam": _stats(p[..., 0]), "eta": _stats(p[..., 1]),
                 "target_entropy": float(e.mean()),
                 "pred_entropy": float(np.concatenate(pents).mean()),
                 "expected_norm": float(np.concatenate(norms).mean())}
    res["heads"] = {h: {"lam": _stats(p[:, k, 0]), "eta": _stats(p[:, k, 1]),
                        "target_entropy": float(e[:, k].mean())} for k, h in enumerate(HEADS)}
    return res


def _f(x, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _per_image_mae(path: Path) -> dict[str, float]:
    with open(path, newline="") as f:
        return {r["name"]: (float(r["err_pitch"]) + float(r["err_yaw"]) + float(r["err_roll"]))
                / 3.0 for r in csv.DictReader(f) if r.get("err_yaw")}


def confidence_error_spearman(path: Path) -> float:
    """Spearman rank correlation of per-image confidence and per-image MAE."""
    from scipy.stats import spearmanr

    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("err_yaw")]
    conf = [float(r["confidence"]) for r in rows]
    err = [(float(r["err_pitch"]) + float(r["err_yaw"]) + float(r["err_roll"])) / 3 for r in rows]
    return float(spearmanr(conf, err).statistic)


def paired_delta(a: dict[str, float], b: dict[str, float], n_boot: int = 2000,
                 seed: int = 0) -> tuple[float, float, float]:
    """Mean of ``b - a`` over the images both hold, and its 95 % bootstrap interval."""
    names = sorted(set(a) & set(b))
    d = np.array([b[k] - a[k] for k in names])
    rng = np.random.default_rng(seed)
    boot = d[rng.integers(0, len(d), (n_boot, len(d)))].mean(axis=1)
    return float(d.mean()), float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))


def table(out: Path, variants: list[str]) -> str:
    ref = out / variants[0] / "per_image.csv"
    ref_err = _per_image_mae(ref) if ref.is_file() else None
    lines = ["| variant | target | adaptive | MAE | pitch | yaw | roll | MAEV | "
             f"MAE - {variants[0]} [95% CI] | mean lam | mean eta | lam<0 | target entropy | "
             "pred entropy | mean abs(E v) | rho(conf, err) | train s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        run = out / v
        if not (run / "eval.json").is_file():
            lines.append(f"| {v} | (not run) |||||||||||||||")
            continue
        ev = json.loads((run / "eval.json").read_text())
        pa = json.loads((run / "params.json").read_text())
        secs = (run / "train_seconds").read_text().strip() \
            if (run / "train_seconds").is_file() else "-"
        delta, rho = "-", "-"
        if (run / "per_image.csv").is_file():
            rho = _f(confidence_error_spearman(run / "per_image.csv"))
        if ref_err is not None and (run / "per_image.csv").is_file() and v != variants[0]:
            m, lo, hi = paired_delta(ref_err, _per_image_mae(run / "per_image.csv"))
            delta = f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]"
        lines.append(
            f"| {v} | {pa['target']} | {pa['adaptive']} | {_f(ev['mae'])} | {_f(ev['pitch'])} | "
            f"{_f(ev['yaw'])} | {_f(ev['roll'])} | {_f(ev['maev'])} | {delta} | "
            f"{_f(pa['lam']['mean'])} | "
            f"{_f(pa['eta']['mean'])} | {_f(pa['lam']['frac_negative'])} | "
            f"{_f(pa['target_entropy'], 3)} | {_f(pa.get('pred_entropy'), 3)} | "
            f"{_f(pa.get('expected_norm'), 3)} | {rho} | {secs} |")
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
        print(json.dumps({k: res[k] for k in ("lam", "eta", "target_entropy", "pred_entropy",
                                              "expected_norm")}))
    else:
        print(table(args.out, args.variants), end="")


if __name__ == "__main__":
    main()
