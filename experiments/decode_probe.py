"""How a checkpoint's decoding changes its validation figures (a measurement, not a test).

    python experiments/decode_probe.py CHECKPOINT --synth-val DIR [--aflw DIR]
                                  [--temperatures 1 0.6 0.4 0.25 0.1 0.05]
                                  [--ensemble MODEL ...]

For each decode temperature T (``softmax(logits / T)``; T = 1 is the paper's expectation)
and with / without test-time flip averaging (``geometry.flip_average`` of the crop and its
mirror), the figures of CHECKPOINT on the synthetic val split (MAE, MAEV, yaw) and on
``aflw-yaw-val`` (real, yaw only, the whole 120 px crop), with the median confidence (mean
column norm, the CSV's ``confidence``). ``--ensemble``: also the mean of CHECKPOINT's raw
matrices (T = 1) and each MODEL's (.onnx or .pt), with and without flip averaging: what two
networks in one file would give for the same cost as flip averaging. Validation data only.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from asgexport.onnx_export import tempered_outputs

from asgpose import evaluate as ev
from asgpose import geometry, preprocess
from asgpose.models import load_checkpoint

REPO = Path(__file__).resolve().parents[1]


class Mirrored:
    """A predictor run on mirrored crops (its raw output is not mapped back)."""

    def __init__(self, inner):
        self.inner, self.input_size = inner, inner.input_size

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return self.inner.to_input(crops_bgr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.inner.predict(np.ascontiguousarray(x[..., ::-1]))


class LogitRecorder:
    """A checkpoint's predictor that also keeps its lattice logits ``(B, 3, M)``."""

    def __init__(self, model, mirror: bool = False):
        self.model, self.mirror, self.logits = model, mirror, []
        self.input_size = int(model.config["input_size"])

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        return preprocess.to_input(crops_bgr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self.mirror:
            x = x[..., ::-1]
        with torch.no_grad():
            out = self.model(torch.from_numpy(np.ascontiguousarray(x, np.float32)))
        self.logits.append(out["logits"].double().numpy())
        return out["matrix"].numpy()


def decode(logits: np.ndarray, lattice: torch.Tensor, temperature: float) -> np.ndarray:
    """``(N, 3, M)`` logits -> ``(N, 3, 3)`` raw matrices, as the exported file decodes them."""
    out = tempered_outputs(torch.from_numpy(logits), lattice, temperature)
    return out["matrix"].numpy()


def line(records, M: np.ndarray) -> str:
    res, _ = ev.summarize(records, M, np.ones(len(records), bool))
    bins = " / ".join(f"{b['yaw']:.2f}" for b in res["bins"].values())
    conf = np.median(np.linalg.norm(M, axis=-2).mean(axis=-1))
    full = "" if res["mae"] is None else f"MAE {res['mae']:.3f} MAEV {res['maev']:.4f} "
    return f"{full}yaw {res['yaw']:.3f} (bins {bins}) confidence {conf:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--synth-val", type=Path, required=True,
                    help="synthetic val renders (asgpose synth --split val)")
    ap.add_argument("--aflw", type=Path, default=REPO.parent / "shared" / "data" / "aflw-yaw-val")
    ap.add_argument("--temperatures", type=float, nargs="+",
                    default=[1.0, 0.6, 0.4, 0.25, 0.1, 0.05])
    ap.add_argument("--ensemble", type=Path, nargs="*", default=[])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    model, _ = load_checkpoint(args.checkpoint)
    lattice = model.lattice.double()
    for name, root, fmt in (("synthetic val", args.synth_val, "csv"),
                            ("aflw-yaw-val", args.aflw, "aflw-yaw")):
        if not root.is_dir():
            print(f"{name}: skipped ({root} absent)")
            continue
        records = ev.read_dataset(fmt, root)
        logits = []
        for mirror in (False, True):
            rec = LogitRecorder(model, mirror)
            _, found = ev.predict_records(rec, records, rec.input_size, progress=False)
            if not found.all():
                raise SystemExit(f"error: {root}: some records have no face box")
            logits.append(np.concatenate(rec.logits))
        print(f"{name} ({len(records)} images), {args.checkpoint}:")
        for t in args.temperatures:
            plain = decode(logits[0], lattice, t)
            flipped = geometry.flip_average(plain, decode(logits[1], lattice, t))
            print(f"  T {t:<5g} plain  {line(records, plain)}")
            print(f"  T {t:<5g} flip   {line(records, flipped)}")
        own = decode(logits[0], lattice, 1.0), decode(logits[1], lattice, 1.0)
        for other in args.ensemble:
            pred = ev.load_predictor(other, threads=args.threads)
            size = pred.input_size or model.config["input_size"]
            M, _ = ev.predict_records(pred, records, size, progress=False)
            Mm, _ = ev.predict_records(Mirrored(pred), records, size, progress=False)
            print(f"  {other.name} alone          {line(records, M)}")
            print(f"  mean with {other.name}       {line(records, (own[0] + M) / 2)}")
            both = (geometry.flip_average(*own) + geometry.flip_average(M, Mm)) / 2
            print(f"  mean with {other.name}, flip {line(records, both)}")


if __name__ == "__main__":
    main()
