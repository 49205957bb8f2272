"""Signed yaw error by yaw bin on real faces: where a model under- or over-turns.

    python experiments/yaw_bias.py [--model M.onnx|M.pt] [--data ../shared/data/aflw-yaw-val]
                               [--[no-]flip-average]
                               [--fsanet ../shared/peers/fsanet] [--edges -100 -75 ... 100]

Per bin of the true yaw (negative and positive sides apart), the mean signed error
(predicted - true yaw) and the MAE, for the model (default: the shipped one, run as asgapp
runs it: with its own flip-averaging default) and, when its
folder is there, the FSA-Net peer (trained on real 300W-LP; comparison only: never a teacher).
A bias shared by both is the labels' (AFLW's profile yaws run past what 300W-LP-style fits
give); one the peer does not have is the model's. Whole 120 px crops, as the bar's protocol.
Validation data only; prints a table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from asgpose import evaluate, geometry

REPO = Path(__file__).resolve().parents[1]
EDGES = [-100, -75, -60, -45, -30, -15, 0, 15, 30, 45, 60, 75, 100]


class FsaNetPeer:
    """The two FSA-Net ONNX ports, averaged; yaw only (pitch and roll are not compared).

    ``predict`` ``(B, 3, 64, 64)`` -> ``(B, 3, 3)``: the matrix of (0, yaw, 0)."""

    input_size = 64
    description = "fsanet (1x1 + var)"

    def __init__(self, folder: Path):
        import onnxruntime as ort

        paths = sorted(folder.glob("fsanet-*.onnx"))
        if not paths:
            raise SystemExit(f"yaw_bias: no fsanet-*.onnx in {folder}")
        self.sessions = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
                         for p in paths]

    def to_input(self, crops_bgr: np.ndarray) -> np.ndarray:
        x = (crops_bgr.astype(np.float32) - 127.5) / 128.0
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2))

    def predict(self, x: np.ndarray) -> np.ndarray:
        yaw = np.zeros(len(x))
        for s in self.sessions:
            name = s.get_inputs()[0].name
            # The ports take one image at a time.
            yaw += np.array([s.run(None, {name: xi[None]})[0].ravel()[0] for xi in x])
        yaw /= len(self.sessions)
        return geometry.euler_deg_to_matrix(np.stack([0 * yaw, yaw, 0 * yaw], axis=-1))


def signed_table(rows: list[dict], edges: list[float] = EDGES
                 ) -> dict[tuple[float, float] | tuple[str, str], tuple[int, float, float]]:
    """``{(lo, hi): (n, mean signed error, MAE)}`` per true-yaw bin, plus ``("all", "")``."""
    t = np.array([r["true_yaw"] for r in rows if "true_yaw" in r], np.float64)
    p = np.array([r["pred_yaw"] for r in rows if "true_yaw" in r], np.float64)
    out = {}
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (t >= lo) & (t < hi) if hi < edges[-1] else (t >= lo) & (t <= hi)
        out[(lo, hi)] = (int(m.sum()), float((p - t)[m].mean()), float(np.abs(p - t)[m].mean()))
    out[("all", "")] = (len(t), float((p - t).mean()), float(np.abs(p - t).mean()))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared/data/aflw-yaw-val")
    ap.add_argument("--fsanet", type=Path, default=REPO.parent / "shared/peers/fsanet")
    ap.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                    help="default: the model file's own (asgpose.flip_average), as asgapp")
    ap.add_argument("--edges", type=float, nargs="+", default=EDGES,
                    help="true-yaw bin edges (deg), increasing")
    a = ap.parse_args()
    if len(a.edges) < 2 or np.any(np.diff(a.edges) <= 0):
        raise SystemExit("yaw_bias: --edges needs at least two increasing values")
    a.edges = [int(e) if float(e).is_integer() else e for e in a.edges]
    try:
        records = evaluate.read_dataset("aflw-yaw", a.data)
        models = [evaluate.as_run(evaluate.load_predictor(a.model), a.flip_average)]
    except evaluate.EvalError as e:
        raise SystemExit(f"yaw_bias: {e}") from None
    if a.fsanet.is_dir():
        models.append(FsaNetPeer(a.fsanet))
    tables = []
    for m in models:
        _, rows = evaluate.evaluate_with_rows(m, records, progress=False)
        tables.append((m.description, signed_table(rows, a.edges)))
    print("true yaw     n   " + "   ".join(f"{d[:22]:>22s}" for d, _ in tables))
    print("                 " + "   ".join(f"{'signed':>10s} {'MAE':>11s}" for _ in tables))
    for key in tables[0][1]:
        n = tables[0][1][key][0]
        label = f"{key[0]}..{key[1]}" if key[1] != "" else "all"
        print(f"{label:>10s} {n:5d}  " + "   ".join(f"{t[key][1]:+10.2f} {t[key][2]:11.2f}"
                                                  for _, t in tables))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
