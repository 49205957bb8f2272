"""How much of a model's real-face yaw error a peer shares: the labels' own floor, by |yaw|.

    python experiments/yaw_error_floor.py PER_IMAGE.csv [--plot docs/images/yaw_error_floor.png]

PER_IMAGE.csv is ``asgpose eval --format aflw-yaw --per-image`` output on aflw-yaw-val. On the
faces the peer file (``peer_mediapipe_pose.csv``: MediaPipe FaceMesh with a canonical fit)
has a pose for, per bin of the label's |yaw|: the model's yaw MAE against the label, the
peer's against the label, the model's against the peer, and the median signed difference
(model minus peer, + = the model turns further). Two estimators that agree with each other
far better than either agrees with the label point at the label's noise, which no model can
learn away; where they disagree, the model (or the peer) has room. ``--plot`` draws the three
MAE curves (OpenCV, no matplotlib). Validation only: nothing is fitted.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PEER = REPO.parent / "shared" / "data" / "aflw-yaw-val" / "peer_mediapipe_pose.csv"
EDGES = (0, 10, 20, 30, 45, 60, 75, 90, 100)


def load(per_image: Path, peer: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """-> label yaw, model yaw, peer yaw ``(N,)`` on the faces both have; rows in the CSV."""
    with open(per_image, newline="") as f:
        rows = {r["name"]: r for r in csv.DictReader(f)}
    with open(peer, newline="") as f:
        mp = {r["name"]: float(r["mp_yaw"]) for r in csv.DictReader(f) if r["mp_yaw"]}
    names = [n for n in rows if n in mp and rows[n]["pred_yaw"]]
    t = np.array([float(rows[n]["true_yaw"]) for n in names])
    p = np.array([float(rows[n]["pred_yaw"]) for n in names])
    q = np.array([mp[n] for n in names])
    return t, p, q, len(rows)


def table(t: np.ndarray, p: np.ndarray, q: np.ndarray) -> list[dict[str, float]]:
    """One dict per bin of |t| (:data:`EDGES`, then all): n and the four figures."""
    a = np.abs(t)
    out = []
    for lo, hi in [*zip(EDGES[:-1], EDGES[1:], strict=True), (EDGES[0], EDGES[-1])]:
        m = (a >= lo) & (a < hi)
        if not m.any():
            continue
        out.append({"lo": lo, "hi": hi, "n": int(m.sum()),
                    "model": float(np.abs(p - t)[m].mean()),
                    "peer": float(np.abs(q - t)[m].mean()),
                    "model_vs_peer": float(np.abs(p - q)[m].mean()),
                    "signed": float(np.median(((p - q) * np.sign(t))[m]))})
    return out


def plot(rows: list[dict[str, float]], path: Path) -> None:
    """The three MAE curves over the bins (the last row, all faces, left out)."""
    import cv2

    bins = rows[:-1]
    W, H, L, R, T, B = 640, 360, 56, 16, 34, 48
    img = np.full((H, W, 3), 255, np.uint8)
    top = max(max(r[k] for k in ("model", "peer", "model_vs_peer")) for r in bins)
    top = 5.0 * np.ceil(top / 5.0)
    xs = [L + (i + 0.5) * (W - L - R) / len(bins) for i in range(len(bins))]

    def y(v: float) -> int:
        return int(round(H - B - v / top * (H - T - B)))

    for v in np.arange(0, top + 1e-9, 5.0):
        cv2.line(img, (L, y(v)), (W - R, y(v)), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.0f}", (L - 28, y(v) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (80, 80, 80), 1, cv2.LINE_AA)
    for x, r in zip(xs, bins, strict=True):
        cv2.putText(img, f"{r['lo']}-{r['hi']}", (int(x) - 18, H - B + 18),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(img, "|label yaw| (deg)", (W // 2 - 60, H - 10), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "yaw MAE (deg)", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                cv2.LINE_AA)
    series = (("model", "model vs label", (200, 90, 30)),
              ("peer", "MediaPipe vs label", (40, 120, 230)),
              ("model_vs_peer", "model vs MediaPipe", (60, 170, 60)))
    for k, (key, label, col) in enumerate(series):
        pts = np.array([[int(x), y(r[key])] for x, r in zip(xs, bins, strict=True)], np.int32)
        cv2.polylines(img, [pts], False, col, 2, cv2.LINE_AA)
        for px, py in pts:
            cv2.circle(img, (int(px), int(py)), 3, col, -1, cv2.LINE_AA)
        lx = 150 + 165 * k
        cv2.line(img, (lx, T - 8), (lx + 20, T - 8), col, 2, cv2.LINE_AA)
        cv2.putText(img, label, (lx + 24, T - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.png")
    if not cv2.imwrite(str(tmp), img, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"error: cannot write {path}")
    tmp.replace(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("per_image", type=Path, help="asgpose eval --per-image CSV (aflw-yaw-val)")
    ap.add_argument("--peer", type=Path, default=PEER, help="peer_mediapipe_pose.csv")
    ap.add_argument("--plot", type=Path, default=None, help="PNG of the three MAE curves")
    a = ap.parse_args()
    for f in (a.per_image, a.peer):
        if not f.is_file():
            print(f"error: not found: {f}")
            return 2
    t, p, q, n_rows = load(a.per_image, a.peer)
    rows = table(t, p, q)
    print(f"{len(t)} of {n_rows} faces have a peer pose")
    print("| \\|label yaw\\| | n | model vs label | peer vs label | model vs peer | "
          "median model - peer (+ = turns further) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        name = "all" if r is rows[-1] else f"{r['lo']}-{r['hi']}"
        print(f"| {name} | {r['n']} | {r['model']:.2f} | {r['peer']:.2f} | "
              f"{r['model_vs_peer']:.2f} | {r['signed']:+.2f} |")
    if a.plot is not None:
        plot(rows, a.plot)
        print(f"wrote {a.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
