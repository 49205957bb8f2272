"""Which per-face score tracks a model's error on real faces (issue 23, "a confidence worth its
column"): validation only, nothing is fitted.

    python experiments/confidence_probe.py [--model M.onnx] [--data ../shared/data/aflw-yaw-val]
                                           [--conf-model M_WITH_TABLES.onnx]

For each aflw-yaw-val crop (the whole crop, flip averaging as the file says): the absolute
yaw error, and candidate scores of how unsure the model is:

* ``flip``: the angle (deg) between the pose of the crop and the mirrored-back pose of its
  mirror (computed anyway when flip averaging is on);
* ``spread_T1``: 1 - mean column norm of the expected vectors at decode temperature 1
  (the predicted distributions' spread; the file's own T is usually far lower);
* ``spread_T<t>`` (``--temperatures``): the same at other decode temperatures, from the
  crop's logits alone (no flip), to see which temperature's spread tracks the error;
* ``norm_file``: 1 - the CSV's current ``confidence`` (mean column norm at the file's T);
* ``abs_yaw``: the predicted |yaw| itself (a pose prior: real profiles are the hard faces);
* ``flip_yaw``: the yaw alone of ``flip``, |yaw(crop) - yaw(mirror, mirrored back)|;
* ``yawvar_T1``, ``yawvar_T0.1``: the left and front heads' spread along the direction in
  which a yaw turn moves their expected vectors, at T 1 and 0.1, crop and mirror averaged
  (the spread that is unsureness about yaw itself);
* ``ortho``: how far the three heads disagree, the mean angle (deg) between each expected
  column's direction and the same column of the nearest rotation (three heads that each see
  the face the same way give orthogonal columns, and the SVD then moves nothing);
* ``runtime_conf`` (with ``--conf-model``, the same network with ``asgpose.confidence_quantiles``
  from ``python -m asgexport.confidence``): 1 - the CSV's confidence as the runtime computes
  it, through ``asgapp.estimator`` (1 - the mean of the percentiles of 1 - norm and |yaw| on
  the synthetic val split: a rank sum whose ranks come from training-domain data).

Prints each score's Spearman correlation with the absolute yaw error and the yaw MAE of the
most and least confident quarters.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from asgpose import evaluate as ev
from asgpose import geometry
from asgpose.datasets import read_dataset
from asgpose.datasets.records import load_image
from asgpose.models.onnx_weights import model_from_onnx

REPO = Path(__file__).resolve().parents[1]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a)).astype(np.float64)
    rb = np.argsort(np.argsort(b)).astype(np.float64)
    return float(np.corrcoef(ra, rb)[0, 1])


def _yaw_variance(logits: torch.Tensor, lattice: torch.Tensor, t: float) -> np.ndarray:
    """``(B,)`` spread of the left and front heads' distributions along the direction a yaw
    turn moves their expected vector (camera up axis x the vector): the part of the spread
    that is unsureness about yaw, where ``1 - norm`` mixes in every direction. ``logits``
    ``(B, 3, N)``, ``lattice`` ``(N, 3)``."""
    p = torch.softmax(logits.double() / t, dim=-1)                 # (B, 3, N)
    u = lattice.double()
    m = p @ u                                                       # (B, 3, 3) rows
    tang = torch.stack([m[..., 2], torch.zeros_like(m[..., 0]), -m[..., 0]], -1)
    tang = tang / tang.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    proj = torch.einsum("nd,bkd->bkn", u, tang) - (m * tang).sum(-1, keepdim=True)
    var = (p * proj**2).sum(-1)                                     # (B, 3)
    return var[:, [0, 2]].mean(-1).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=REPO / "app" / "models" /
                    "asgpose_default.onnx")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" /
                    "aflw-yaw-val")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--conf-model", type=Path, default=None,
                    help="the model with confidence tables (asgexport.confidence)")
    ap.add_argument("--temperatures", default="",
                    help="comma-separated decode temperatures whose spread to score too")
    args = ap.parse_args()
    temps = [float(t) for t in args.temperatures.split(",") if t]
    torch.set_num_threads(args.threads)
    recs = read_dataset(args.data, "aflw-yaw")[: args.n]
    onnx_pred = ev.OnnxPredictor(args.model, args.threads)
    model = model_from_onnx(args.model)
    size = int(model.config["input_size"])
    scored = None
    if args.conf_model is not None:
        from asgapp.estimator import PoseEstimator, postprocess

        scored = PoseEstimator(args.conf_model, threads=args.threads)
        if scored.confidence_quantiles is None:
            raise SystemExit(f"{args.conf_model} has no asgpose.confidence_quantiles")
    errs, flip, spread, norm, ayaw, runtime = [], [], [], [], [], []
    col_norm, ortho = [], []
    flip_yaw, yawvar = [], {t: [] for t in (1.0, 0.1)}
    spread_t: dict[str, list[np.ndarray]] = {f"spread_T{t:g}": [] for t in temps}
    for lo in range(0, len(recs), 64):
        batch = recs[lo:lo + 64]
        crops = np.stack([load_image(r) for r in batch])
        from asgpose import crop

        crops = np.stack([crop.crop(c, crop.box_or_image(None, c), size) for c in crops])
        x = onnx_pred.to_input(crops)
        xm = onnx_pred.to_input(crops[:, :, ::-1])
        M = np.asarray(onnx_pred.predict(x), np.float64).reshape(-1, 3, 3)
        Mm = np.asarray(onnx_pred.predict(xm), np.float64).reshape(-1, 3, 3)
        Mb = geometry.mirror_x(Mm)
        Mf = geometry.flip_average(M, Mm) if onnx_pred.flip_average else M
        R = geometry.nearest_rotation(Mf)
        yaw = geometry.matrix_to_euler_deg(R)[:, 1]
        errs.append(np.abs(yaw - np.array([r.yaw_deg for r in batch])))
        ayaw.append(np.abs(yaw))
        flip.append(geometry.geodesic_deg(geometry.nearest_rotation(M),
                                          geometry.nearest_rotation(Mb)))
        norm.append(1 - np.linalg.norm(Mf, axis=-2).mean(-1))
        col_norm.append(1 - np.linalg.norm(Mf, axis=-2))
        unit = Mf / np.linalg.norm(Mf, axis=-2, keepdims=True)
        cos = np.clip((unit * R).sum(-2), -1.0, 1.0)
        ortho.append(np.degrees(np.arccos(cos)).mean(-1))
        yaw_a = geometry.matrix_to_euler_deg(geometry.nearest_rotation(M))[:, 1]
        yaw_b = geometry.matrix_to_euler_deg(geometry.nearest_rotation(Mb))[:, 1]
        flip_yaw.append(np.abs(yaw_a - yaw_b))
        with torch.no_grad():
            out = model(torch.from_numpy(x))
            out_m = model(torch.from_numpy(xm))
        for t, acc in yawvar.items():
            acc.append(0.5 * (_yaw_variance(out["logits"], model.lattice, t)
                              + _yaw_variance(out_m["logits"], model.lattice, t)))
        spread.append(1 - np.linalg.norm(out["matrix"].numpy(), axis=-2).mean(-1))
        for t in temps:
            vec = torch.softmax(out["logits"] / t, dim=-1) @ model.lattice  # (B, 3, 3) rows
            spread_t[f"spread_T{t:g}"].append(1 - vec.norm(dim=-1).mean(-1).numpy())
        if scored is not None:
            # The runtime's own path: its flip default, its post-processing and tables.
            raw_s, resid = scored.infer_scores(crops)  # resid: a points head's, else None
            p = postprocess(raw_s, scored.confidence_quantiles, resid)
            if np.abs(p.euler_deg[:, 1] - yaw).max() > 1e-3:
                raise SystemExit(f"{args.conf_model} is not the network of {args.model}")
            runtime.append(1 - p.confidence)
    err = np.concatenate(errs)
    print(f"{args.model.name}: {len(err)} faces, yaw MAE {err.mean():.2f}")
    print("| score | Spearman with abs. yaw error | MAE, most confident 25 % | least "
          "confident 25 % |")
    print("|---|---|---|---|")
    scores = {k: np.concatenate(v) for k, v in
              (("flip", flip), ("spread_T1", spread), ("norm_file", norm),
               ("abs_yaw", ayaw), ("ortho", ortho), ("runtime_conf", runtime),
              ("flip_yaw", flip_yaw), ("yawvar_T1", yawvar[1.0]), ("yawvar_T0.1", yawvar[0.1]),
               *spread_t.items()) if v}
    # Combinations without fitted weights: the sum of the scores' ranks (each in [0, 1]).
    ranks = {k: np.argsort(np.argsort(v)) / (len(v) - 1) for k, v in scores.items()}
    scores["flip+norm_file"] = ranks["flip"] + ranks["norm_file"]
    scores["flip+spread_T1"] = ranks["flip"] + ranks["spread_T1"]
    scores["abs_yaw+norm_file"] = ranks["abs_yaw"] + ranks["norm_file"]
    scores["abs_yaw+norm_file+flip"] = ranks["abs_yaw"] + ranks["norm_file"] + ranks["flip"]
    scores["abs_yaw+ortho"] = ranks["abs_yaw"] + ranks["ortho"]
    scores["abs_yaw+norm_file+ortho"] = ranks["abs_yaw"] + ranks["norm_file"] + ranks["ortho"]
    for key in ("flip_yaw", "yawvar_T1", "yawvar_T0.1"):
        scores[f"abs_yaw+{key}"] = ranks["abs_yaw"] + ranks[key]
        scores[f"abs_yaw+norm_file+{key}"] = (ranks["abs_yaw"] + ranks["norm_file"]
                                              + ranks[key])
    for key in spread_t:
        scores[f"abs_yaw+{key}"] = ranks["abs_yaw"] + ranks[key]
    # Each column's own spread: yaw turns the x and z columns, not y (the up axis).
    cols = np.concatenate(col_norm)
    for j, axis in enumerate("xyz"):
        scores[f"norm_{axis}"] = cols[:, j]
    scores["norm_xz"] = cols[:, [0, 2]].mean(-1)
    r_xz = np.argsort(np.argsort(scores["norm_xz"])) / (len(err) - 1)
    scores["abs_yaw+norm_xz"] = ranks["abs_yaw"] + r_xz
    for name, s in scores.items():
        q1, q3 = np.quantile(s, [0.25, 0.75])
        print(f"| {name} | {spearman(s, err):.3f} | {err[s <= q1].mean():.2f} | "
              f"{err[s >= q3].mean():.2f} |")


if __name__ == "__main__":
    main()
