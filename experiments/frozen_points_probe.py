"""A landmark head on the shipped file's frozen features, for confidence (issue 23, item 4).

Session 15 found one score that added to the runtime's confidence pair: how far a landmark
head's 21 points are from any view of a rigid face (the weak-perspective fit's residual over
its scale). That head was trained with the network, and the shipped file has none. This
probe asks whether a head fitted on the shipped file's *frozen* pooled features does the same.
If so, the head is one ``Gemm`` spliced into the file after the pooling, the pose outputs stay
bit-identical, and only the confidence changes.

Everything fitted comes from renders:

- the head: ridge regression from the pooled features of ``--train`` renders (and of their
  mirrors, with mirrored, re-indexed points) to the 21 normalised points;
- the ridge strength: the lowest point error on ``--synth-val``;
- the rigid template: :func:`asgpose.points_head.fit_template` on ``--synth-val``'s exact points;
- the confidence's rank tables: quantiles of each score on ``--synth-val``, as
  ``asgexport.confidence`` makes them.

The real set only scores: Spearman of each confidence with the absolute yaw error, and the
yaw MAE of the most and least confident quarters.

    python experiments/frozen_points_probe.py --train WORK/synth/train_v9ab_128 \
        --synth-val WORK/synth/val_v9ab_128 [--real ../shared/data/aflw-yaw-val] [--n N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "experiments"))

#: The pooled backbone features in the legacy export of ``resnet18_half``.
FEATURE_TENSOR = "/backbone/net/Flatten_output_0"


def feature_session(model: Path, threads: int):
    """An onnxruntime session of ``model`` that also returns :data:`FEATURE_TENSOR`."""
    import onnx
    import onnxruntime as ort

    proto = onnx.load(str(model))
    if not any(FEATURE_TENSOR in n.output for n in proto.graph.node):
        raise SystemExit(f"error: {model} has no tensor {FEATURE_TENSOR}")
    proto.graph.output.append(onnx.helper.make_tensor_value_info(
        FEATURE_TENSOR, onnx.TensorProto.FLOAT, None))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    return ort.InferenceSession(proto.SerializeToString(), opts,
                                providers=["CPUExecutionProvider"])


def run_crops(est, sess, crops: np.ndarray, batch: int = 64) -> dict[str, np.ndarray]:
    """``crops`` ``(N, S, S, 3)`` BGR -> raw matrices and features of each crop and its mirror:
    ``M``, ``Mm`` ``(N, 3, 3)``, ``F``, ``Fm`` ``(N, C)``."""
    out: dict[str, list] = {"M": [], "Mm": [], "F": [], "Fm": []}
    name = sess.get_inputs()[0].name
    for lo in range(0, len(crops), batch):
        c = crops[lo:lo + batch]
        x = est.to_input(c)
        k = len(x)
        M, F = sess.run(["matrix", FEATURE_TENSOR],
                        {name: np.concatenate([x, np.ascontiguousarray(x[..., ::-1])])})
        out["M"].append(M[:k])
        out["Mm"].append(M[k:])
        out["F"].append(F[:k])
        out["Fm"].append(F[k:])
    return {k: np.concatenate(v).astype(np.float64) for k, v in out.items()}


def mirror_points(u: np.ndarray) -> np.ndarray:
    """Normalised points ``(N, 21, 2)`` of a crop -> those of its mirror (x negated, each
    point's twin in its place)."""
    from asgpose.face_points import AFLW21_FLIP

    m = u[:, list(AFLW21_FLIP)].copy()
    m[..., 0] *= -1
    return m


def ridge(F: np.ndarray, Y: np.ndarray, lam: float, mu: np.ndarray, sd: np.ndarray):
    """Ridge weights ``(C + 1, D)`` of standardised features -> targets ``Y`` ``(N, D)``."""
    Z = (F - mu) / sd
    Z1 = np.hstack([Z, np.ones((len(Z), 1))])
    reg = lam * np.eye(Z1.shape[1])
    reg[-1, -1] = 0.0
    return np.linalg.solve(Z1.T @ Z1 + reg, Z1.T @ Y)


def predict(W: np.ndarray, F: np.ndarray, mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    Z = (F - mu) / sd
    return (np.hstack([Z, np.ones((len(Z), 1))]) @ W).reshape(len(F), -1, 2)


def residuals(u: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Points ``(N, K, 2)`` -> each set's weak-perspective fit residual (RMS) over its scale
    (:func:`asgpose.geometry.points_residual`, what the runtimes compute)."""
    from asgpose import geometry

    return geometry.points_residual(u, X)


def fit_mlp(F: np.ndarray, Y: np.ndarray, hidden: int, epochs: int = 40, seed: int = 0):
    """One head (:func:`asgpose.points_head.fit_member`): a function of new features,
    ``(N, C)`` -> ``(N, D)``."""
    from asgpose.points_head import fit_member

    return fit_member(F, Y, hidden, epochs, seed)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a)).astype(np.float64)
    rb = np.argsort(np.argsort(b)).astype(np.float64)
    return float(np.corrcoef(ra, rb)[0, 1])


def load_crops(recs, size: int, whole: bool) -> np.ndarray:
    from asgpose import crop
    from asgpose.datasets.records import load_image

    out = []
    for r in recs:
        img = load_image(r)
        box = crop.box_or_image(None if whole else r.box, img)
        out.append(crop.crop(img, box, size))
    return np.stack(out)


def scores_of(run: dict, W, mu, sd, X) -> dict[str, np.ndarray]:
    """The runtime's two scores (flip averaged, as the file runs) and the points' residual,
    crop and mirror averaged."""
    from asgpose import geometry

    Mf = geometry.flip_average(run["M"], run["Mm"])
    R = geometry.nearest_rotation(Mf)
    yaw = geometry.matrix_to_euler_deg(R)[:, 1]
    res = 0.5 * (residuals(predict(W, run["F"], mu, sd), X)
                 + residuals(predict(W, run["Fm"], mu, sd), X))
    return {"one_minus_norm": 1 - np.linalg.norm(Mf, axis=-2).mean(-1),
            "abs_yaw": np.abs(yaw), "residual": res, "yaw": yaw}


def rank_from(table: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The fraction of ``table`` below each value: a percentile from training-domain data."""
    return np.searchsorted(np.sort(table), v, side="right") / len(table)


def main() -> None:
    from asgapp.estimator import PoseEstimator

    from asgpose.datasets import read_dataset
    from asgpose.geometry import to_camera_orientation as label_to_view
    from asgpose.points_head import fit_template

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=REPO / "app/models/asgpose_default.onnx")
    ap.add_argument("--train", type=Path, nargs="+", required=True)
    ap.add_argument("--synth-val", type=Path, required=True)
    ap.add_argument("--real", type=Path, default=REPO.parent / "shared/data/aflw-yaw-val")
    ap.add_argument("--n", type=int, default=0, help="first N records of each set (0: all)")
    ap.add_argument("--lams", default="1,10,100,1000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--cache", type=Path, default=None,
                    help="a folder to keep each set's features in, and read them back from")
    ap.add_argument("--mlp", type=int, default=0,
                    help="also fit a one-hidden-layer head of this width (torch), and a head "
                         "that regresses the file's own log pose error on the renders")
    ap.add_argument("--seed", type=int, default=0, help="the MLP heads' seed")
    ap.add_argument("--members", type=int, default=1,
                    help="average the points of this many MLP heads (seeds seed, seed + 1, ...)")
    ap.add_argument("--error-train", type=Path, default=None,
                    help="renders the file never trained on (another seed), for the error "
                         "head (with --mlp)")
    a = ap.parse_args()
    if not a.real.is_dir():
        raise SystemExit(f"error: {a.real} not found (research-only data, ../shared)")
    est = PoseEstimator(a.model, threads=a.threads, flip_average=False)
    sess = feature_session(a.model, a.threads)
    S = est.input_size
    t0 = time.time()

    def load(path: Path, fmt: str, whole: bool):
        recs = read_dataset(path, fmt)
        recs = recs[:a.n] if a.n else recs
        cached = a.cache / f"{path.name}_{len(recs)}.npz" if a.cache else None
        if cached is not None and cached.is_file():
            with np.load(cached) as z:
                return recs, {k: z[k] for k in z.files}
        run = run_crops(est, sess, load_crops(recs, S, whole))
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cached, **run)
        print(f"{path.name}: {len(recs)} crops ({time.time() - t0:.0f} s)", flush=True)
        return recs, run

    parts = [load(p, "csv", False) for p in a.train]
    tr = [r for recs, _ in parts for r in recs]
    tr_run = {k: np.concatenate([run[k] for _, run in parts]) for k in parts[0][1]}
    va, va_run = load(a.synth_val, "csv", False)
    u_tr = np.stack([(2 * r.points[:, :2] + 1) / S - 1 for r in tr])
    u_va = np.stack([(2 * r.points[:, :2] + 1) / S - 1 for r in va])
    F = np.concatenate([tr_run["F"], tr_run["Fm"]])
    Y = np.concatenate([u_tr, mirror_points(u_tr)]).reshape(len(F), -1)
    mu, sd = F.mean(0), F.std(0) + 1e-6
    best = None
    out: dict = {"model": a.model.name, "train": [p.name for p in a.train],
                 "synth_val": a.synth_val.name, "point_error_px": {}}
    for lam in (float(v) for v in a.lams.split(",")):
        W = ridge(F, Y, lam, mu, sd)
        e = float(np.linalg.norm(predict(W, va_run["F"], mu, sd) - u_va, axis=-1).mean()
                  * S / 2)
        out["point_error_px"][f"{lam:g}"] = e
        print(f"ridge {lam:g}: synthetic val point error {e:.2f} px", flush=True)
        if best is None or e < best[0]:
            best = (e, lam, W)
    _, lam, W = best
    X, rms = fit_template(u_va, label_to_view(np.stack([r.R for r in va])))
    out.update(lam=lam, template_rms_px=rms * S / 2)

    real, re_run = load(a.real, "aflw-yaw", True)
    syn = scores_of(va_run, W, mu, sd, X)
    rs = scores_of(re_run, W, mu, sd, X)
    err = np.abs(rs["yaw"] - np.array([r.yaw_deg for r in real]))
    out["real_yaw_mae"] = float(err.mean())
    keys = ("one_minus_norm", "abs_yaw", "residual")
    rk = {k: rank_from(syn[k], rs[k]) for k in keys}
    cands = {
        "residual": rs["residual"],
        "runtime pair (ranks from renders)": rk["one_minus_norm"] + rk["abs_yaw"],
        "pair + residual (ranks from renders)": sum(rk.values()),
        "abs_yaw + residual (ranks from renders)": rk["abs_yaw"] + rk["residual"],
    }
    if a.mlp:
        from asgpose import geometry

        # Members of other seeds, averaged: the head's seed alone moves the real Spearman by
        # ~0.01, and an average of K is one head of K times the width.
        heads = [fit_mlp(F, Y, a.mlp, seed=a.seed + i) for i in range(a.members)]

        def mlp_points(f: np.ndarray) -> np.ndarray:
            return np.mean([h(f) for h in heads], axis=0).reshape(len(f), -1, 2)

        e = float(np.linalg.norm(mlp_points(va_run["F"]) - u_va, axis=-1).mean() * S / 2)
        out["mlp_point_error_px"] = e
        print(f"mlp {a.mlp}: synthetic val point error {e:.2f} px", flush=True)

        def mlp_res(run):
            return 0.5 * (residuals(mlp_points(run["F"]), X)
                          + residuals(mlp_points(run["Fm"]), X))

        syn["mlp_residual"], rs["mlp_residual"] = mlp_res(va_run), mlp_res(re_run)
        rk["mlp_residual"] = rank_from(syn["mlp_residual"], rs["mlp_residual"])
        cands["mlp residual"] = rs["mlp_residual"]
        cands["pair + mlp residual (ranks from renders)"] = (
            rk["one_minus_norm"] + rk["abs_yaw"] + rk["mlp_residual"])
        # The file's own error on renders it never trained on, regressed from the features
        # of the crop and its mirror: a learned unsureness, fitted to renders only.
        if a.error_train is not None:
            er, er_run = load(a.error_train, "csv", False)
            R = geometry.nearest_rotation(geometry.flip_average(er_run["M"], er_run["Mm"]))
            dyaw = np.abs(geometry.matrix_to_euler_deg(R)[:, 1]
                          - np.array([r.yaw_deg for r in er]))
            out["error_train_yaw_mae"] = float(dyaw.mean())
            both = np.hstack([er_run["F"], er_run["Fm"]])
            ehead = fit_mlp(both, np.log(dyaw + 0.5)[:, None], a.mlp)

            def cat(run: dict) -> np.ndarray:
                return np.hstack([run["F"], run["Fm"]])

            syn["learned"] = ehead(cat(va_run))[:, 0]
            rs["learned"] = ehead(cat(re_run))[:, 0]
            va_err = np.abs(syn["yaw"] - np.array([r.yaw_deg for r in va]))
            out["learned_synth_val_spearman"] = spearman(syn["learned"], va_err)
            print(f"learned error head: Spearman {out['learned_synth_val_spearman']:.3f} on "
                  "synthetic val", flush=True)
            rk["learned"] = rank_from(syn["learned"], rs["learned"])
            cands["learned error"] = rs["learned"]
            cands["abs_yaw + learned (ranks from renders)"] = rk["abs_yaw"] + rk["learned"]
            cands["pair + learned (ranks from renders)"] = (
                rk["one_minus_norm"] + rk["abs_yaw"] + rk["learned"])
    onset = {k: np.argsort(np.argsort(rs[k])) / (len(err) - 1) for k in keys}
    cands["pair (ranks on the set)"] = onset["one_minus_norm"] + onset["abs_yaw"]
    cands["pair + residual (ranks on the set)"] = sum(onset.values())
    out["scores"] = {}
    print(f"{len(err)} real faces, yaw MAE {err.mean():.2f}")
    print("| score | Spearman | most / least confident 25 % |\n|---|---|---|")
    for name, s in cands.items():
        q1, q3 = np.quantile(s, [0.25, 0.75])
        row = {"spearman": spearman(s, err), "sure_q": float(err[s <= q1].mean()),
               "unsure_q": float(err[s >= q3].mean())}
        out["scores"][name] = row
        print(f"| {name} | {row['spearman']:.3f} | {row['sure_q']:.2f} / "
              f"{row['unsure_q']:.2f} |")
    if a.json:
        a.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
