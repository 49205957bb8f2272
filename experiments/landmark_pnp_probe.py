"""How good a second, geometric pose from a landmark head would be (issue 23, item 3).

A checkpoint trained with ``model.landmarks: 21`` predicts the renders' 21 face points. This
probe fits them to a 3-D template of those points (weak perspective: a scaled rotation plus a
shift, the orthographic Procrustes / PnP of a crop) and compares, on real validation only:

- the ASG-LDL pose (the network's expected vectors, T = 1, no flip);
- the landmark pose (the fit);
- their fusion (the nearest rotation of the two matrices' weighted sum).

The template comes from renders only: the mean shape that best explains the synthetic val
crops' exact point projections under their true rotations (alternating least squares). No
real image fits anything; the real figures compare the three poses.

    python experiments/landmark_pnp_probe.py RUN/best.pt --synth-val WORK/synth/val_v8p_128 \
        --real ../shared/data/aflw-yaw-val [--limit N] [--weights 0.25,0.5]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def label_to_view(R: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` label -> the head's orientation in the camera frame (``D R^T D``,
    :func:`asgpose.geometry.to_camera_orientation`), which turns template points into the
    image's frame; its own inverse."""
    from asgpose import geometry

    return geometry.to_camera_orientation(R)


def weak_perspective_fit(u: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Points ``u`` ``(K, 2)`` seen as ``s A X + c`` -> ``R`` ``(3, 3)`` (rows: ``A``'s two and
    their cross product), ``s`` and the residual ``(K, 2)``. ``X`` ``(K, 3)``."""
    uc, Xc = u - u.mean(0), X - X.mean(0)
    M = np.linalg.lstsq(Xc, uc, rcond=None)[0].T  # (2, 3): uc ~ Xc M^T
    U, S, Vt = np.linalg.svd(M, full_matrices=False)
    A = U @ Vt
    s = float(S.mean())
    R = np.vstack([A, np.cross(A[0], A[1])])
    return R, s, uc - s * Xc @ A.T


def fit_template(u: np.ndarray, R: np.ndarray, iters: int = 30) -> tuple[np.ndarray, float]:
    """:func:`asgpose.points_head.fit_template` (this probe's, moved there in session 22)."""
    from asgpose.points_head import fit_template as fit

    return fit(u, R, iters)


class PointsPredictor:
    """A torch model with the landmark head: ``predict`` returns the matrices and keeps the
    points of each batch in ``points``."""

    def __init__(self, model):
        self.model, self.points = model.eval(), []
        self.input_size = int(model.config["input_size"])

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        from asgpose import preprocess

        return preprocess.to_input(crops_bgr)

    def predict(self, x: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            out = self.model(torch.from_numpy(np.ascontiguousarray(x, np.float32)))
        self.points.append(out["points"].float().numpy())
        return out["matrix"].float().numpy()


def fused(Ma: np.ndarray, Rl: np.ndarray, w: float) -> np.ndarray:
    from asgpose import geometry

    Ra = geometry.nearest_rotation(Ma)
    return geometry.nearest_rotation((1 - w) * Ra + w * Rl)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a)).astype(np.float64)
    rb = np.argsort(np.argsort(b)).astype(np.float64)
    return float(np.corrcoef(ra, rb)[0, 1])


def confidence_table(real, Ma: np.ndarray, Rl: np.ndarray, fits) -> dict:
    """Candidate unsureness scores from the landmarks, beside the runtime's own two (the
    column norm and the predicted |yaw|), each as Spearman with the ASG-LDL pose's absolute
    yaw error and the yaw MAE of the most / least sure quarter. Rank sums take their ranks
    on the set itself, so they are an upper bound for ranks from renders."""
    from asgpose import geometry

    Ra = geometry.nearest_rotation(Ma)
    yaw = geometry.matrix_to_euler_deg(Ra)[:, 1]
    err = np.abs(yaw - np.array([r.yaw_deg for r in real]))
    scores = {
        "norm": 1 - np.linalg.norm(Ma, axis=-2).mean(-1),
        "abs_yaw": np.abs(yaw),
        # How far the points are from any view of the rigid template (scale-free).
        "fit_residual": np.array([np.sqrt((r ** 2).sum(-1).mean()) / max(s, 1e-9)
                                  for _, s, r in fits]),
        # How far the geometric pose is from the distribution's pose.
        "pose_gap": geometry.geodesic_deg(Ra, Rl),
        "yaw_gap": np.abs(yaw - geometry.matrix_to_euler_deg(Rl)[:, 1]),
    }
    rank = {k: np.argsort(np.argsort(v)) / (len(v) - 1) for k, v in scores.items()}
    for combo in (("abs_yaw", "norm"), ("abs_yaw", "norm", "pose_gap"),
                  ("abs_yaw", "norm", "yaw_gap"), ("abs_yaw", "norm", "fit_residual"),
                  ("abs_yaw", "pose_gap"), ("abs_yaw", "yaw_gap")):
        scores["+".join(combo)] = sum(rank[k] for k in combo)
    table = {}
    for name, sc in scores.items():
        q1, q3 = np.quantile(sc, [0.25, 0.75])
        table[name] = {"spearman": spearman(sc, err), "sure_q": float(err[sc <= q1].mean()),
                       "unsure_q": float(err[sc >= q3].mean())}
    return table


def main() -> None:
    from asgpose import evaluate
    from asgpose.datasets import read_dataset
    from asgpose.models import load_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--synth-val", required=True)
    ap.add_argument("--real", required=True)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--weights", default="0.25,0.5")
    ap.add_argument("--json", default="")
    ap.add_argument("--confidence", action="store_true",
                    help="also score each face by how well its points agree with a rigid face "
                         "and with the ASG-LDL pose (Spearman with the ASG-LDL yaw error)")
    a = ap.parse_args()

    model, _ = load_checkpoint(a.checkpoint)
    if "points" not in model(__import__("torch").zeros(1, 3, 128, 128)):
        raise SystemExit("error: the checkpoint has no landmark head (model.landmarks)")
    size = int(model.config["input_size"])
    synth = read_dataset(a.synth_val, "csv")
    u_true = np.stack([(2 * r.points[:, :2] + 1) / size - 1 for r in synth])
    R_true = np.stack([r.R for r in synth])
    X, rms = fit_template(u_true, label_to_view(R_true))
    out: dict = {"template_rms_px": rms * size / 2}

    pred = PointsPredictor(model)
    M, found = evaluate.predict_records(pred, synth, size, progress=False)
    up = np.concatenate(pred.points)
    out["synth_point_error_px"] = float(np.linalg.norm(up - u_true, axis=-1).mean() * size / 2)
    Rl = label_to_view(np.stack([weak_perspective_fit(p, X)[0] for p in up]))
    out["synth_maev"] = {"asg": evaluate.summarize(synth, M, found)[0]["maev"],
                         "landmarks": evaluate.summarize(synth, Rl, found)[0]["maev"]}

    real = evaluate.read_dataset("aflw-yaw", a.real)
    if a.limit:
        real = real[:a.limit]
    pred.points = []
    Mr, fr = evaluate.predict_records(pred, real, size, progress=True)
    upr = np.concatenate(pred.points)
    fits = [weak_perspective_fit(p, X) for p in upr]
    Rlr = label_to_view(np.stack([f[0] for f in fits]))
    if a.confidence:
        keep = np.flatnonzero(fr)
        out["confidence"] = confidence_table([real[i] for i in keep], Mr[keep], Rlr[keep],
                                             [fits[i] for i in keep])
    rows = {"asg": Mr, "landmarks": Rlr}
    for w in (float(v) for v in a.weights.split(",") if v):
        rows[f"fused_{w:g}"] = fused(Mr, Rlr, w)
    for name, mats in rows.items():
        s = evaluate.summarize(real, mats, fr)[0]
        out[name] = {"yaw": s["yaw"], "bins": {b: v["yaw"] for b, v in s["bins"].items()},
                     "peer": {k: s["peer"][k] for k in ("pitch_median", "pitch_mae",
                                                         "roll_mae")} if s.get("peer") else None}
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
