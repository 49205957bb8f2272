"""Learning curve of a training run: validation errors per epoch, drawn with OpenCV.

    python scripts/plot_training.py RUN/metrics.jsonl --out curve.png [--bar 2.5 --bar 8.0]

Lines: synthetic val MAE and yaw MAE (``val``), and the yaw MAE of every monitored real
source (e.g. ``aflw-yaw``); dashed grey lines at the ``--bar`` values. Written atomically.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from asgpose.atomic import atomic_path

COLOURS = [(200, 120, 0), (60, 160, 60), (30, 30, 220), (160, 60, 160), (0, 150, 200)]


def series(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    recs = [json.loads(s) for s in path.read_text().splitlines() if s.strip()]
    epochs = np.array([r["epoch"] for r in recs], float)
    out: dict[str, list[float]] = {}
    for r in recs:
        for src, m in r.items():
            if not isinstance(m, dict):
                continue
            keys = ("mae", "yaw") if src == "val" else ("yaw",)
            for k in keys:
                name = (f"{src} yaw MAE" if src != "val" else
                        "synthetic val MAE (3 angles)" if k == "mae" else "synthetic val yaw MAE")
                out.setdefault(name, []).append(float(m[k]) if m.get(k) is not None
                                                else np.nan)
    return epochs, {k: np.array(v) for k, v in out.items() if len(v) == len(epochs)}


def render(epochs: np.ndarray, lines: dict[str, np.ndarray], bars: list[float],
           title: str, width: int = 900, height: int = 520) -> np.ndarray:
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 50, 60
    hi = max([float(np.nanmax(v)) for v in lines.values()] + bars + [1.0]) * 1.05
    x_lo, x_hi = float(epochs.min()) if len(epochs) else 0.0, float(max(epochs.max(), 2))

    def px(e: float) -> int:
        return int(left + (e - x_lo) / max(x_hi - x_lo, 1e-9) * (width - left - right))

    def py(v: float) -> int:
        return int(top + (1 - v / hi) * (height - top - bottom))

    font = cv2.FONT_HERSHEY_SIMPLEX
    step = 5.0 if hi > 25 else 2.0
    for v in np.arange(0, hi, step):
        cv2.line(img, (left, py(v)), (width - right, py(v)), (235, 235, 235), 1)
        cv2.putText(img, f"{v:.0f}", (left - 35, py(v) + 5), font, 0.45, (80, 80, 80), 1)
    for e in range(int(x_lo), int(x_hi) + 1, max(1, int(x_hi - x_lo) // 10)):
        cv2.putText(img, str(e), (px(e) - 6, height - bottom + 20), font, 0.45, (80, 80, 80), 1)
    cv2.putText(img, "epoch", (width // 2 - 20, height - 15), font, 0.5, (0, 0, 0), 1)
    cv2.putText(img, "deg", (10, top - 10), font, 0.5, (0, 0, 0), 1)
    cv2.putText(img, title, (left, 25), font, 0.55, (0, 0, 0), 1)
    for b in bars:
        for x in range(left, width - right, 14):
            cv2.line(img, (x, py(b)), (min(x + 7, width - right), py(b)), (150, 150, 150), 1)
        cv2.putText(img, f"bar {b:g}", (width - right - 70, py(b) - 4), font, 0.4,
                    (120, 120, 120), 1)
    for i, (name, v) in enumerate(lines.items()):
        c = COLOURS[i % len(COLOURS)]
        pts = [(px(e), py(y)) for e, y in zip(epochs, v, strict=True) if np.isfinite(y)]
        for a, b in zip(pts, pts[1:], strict=False):
            cv2.line(img, a, b, c, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, c, -1, cv2.LINE_AA)
        y_label = top + 20 + 20 * i
        cv2.line(img, (width - 300, y_label - 4), (width - 275, y_label - 4), c, 2)
        last = f" (last {v[np.isfinite(v)][-1]:.2f})" if np.isfinite(v).any() else ""
        cv2.putText(img, name + last, (width - 268, y_label), font, 0.45, (0, 0, 0), 1)
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("metrics", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--bar", type=float, action="append", default=[])
    ap.add_argument("--title", default=None)
    args = ap.parse_args()
    epochs, lines = series(args.metrics)
    img = render(epochs, lines, args.bar, args.title or str(args.metrics))
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise SystemExit(f"error: cannot encode {args.out}")
    with atomic_path(args.out) as tmp:
        tmp.write_bytes(png.tobytes())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
