"""``asgapp plot``: yaw, pitch and roll over time per face, drawn with OpenCV (no matplotlib).

Three stacked panels (yaw, pitch, roll; degrees) sharing the time axis; one colour per
``face_id``; gaps where a face is absent are left open.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import cv2
import numpy as np

from .errors import AppError, ExitCode
from .sinks import check_outputs, reserve_output, write_error

#: BGR palette cycled over face ids.
PALETTE = ((200, 90, 30), (40, 120, 230), (60, 170, 60), (50, 50, 200), (170, 90, 150),
           (90, 90, 90), (30, 170, 200), (150, 150, 20))
ANGLES = ("yaw", "pitch", "roll")
#: Width of one legend entry in pixels; the legend wraps onto more rows past a row's width.
LEGEND_W = 90
LEGEND_ROW_H = 18


def color_for(k: int) -> tuple[int, int, int]:
    """The k-th face's colour: the palette, then hues spaced by the golden angle (distinct
    for any number of faces, where cycling the palette would repeat colours)."""
    if k < len(PALETTE):
        return PALETTE[k]
    hue = int((k - len(PALETTE)) * 137.508) % 180
    hsv = np.array([[[hue, 200, 190]]], np.uint8)
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def load_series(path: str | Path) -> dict[int, dict[str, np.ndarray]]:
    """Per face id: ``frame``, ``t``, ``yaw``, ``pitch``, ``roll`` arrays (CSV row order)."""
    path = Path(path)
    if not path.exists():
        raise AppError(ExitCode.INPUT_UNREADABLE, f"input not found: {path}")
    if not path.is_file():
        raise AppError(ExitCode.INPUT_UNREADABLE, f"not a file: {path}")
    if not os.access(path, os.R_OK):
        raise AppError(ExitCode.INPUT_UNREADABLE, f"input not readable: {path}")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            missing = [c for c in ("frame", "time_s", "face_id", *ANGLES) if c not in header]
            if missing:
                raise AppError(ExitCode.INPUT_UNREADABLE,
                               f"not an asgapp poses CSV (missing {', '.join(missing)}): {path}")
            col = {c: header.index(c) for c in ("frame", "time_s", "face_id", *ANGLES)}
            acc: dict[int, list[tuple[float, ...]]] = {}
            for fields in reader:
                if not fields:
                    continue  # a blank line, as csv.DictReader skips them
                if len(fields) != len(header):
                    # A file cut mid-row (a copy still being written, a full disk).
                    raise AppError(ExitCode.INPUT_UNREADABLE,
                                   f"not an asgapp poses CSV (line {reader.line_num} has "
                                   f"{len(fields)} fields, the header {len(header)}; truncated?)"
                                   f": {path}")
                if not fields[col["face_id"]]:
                    continue
                vals = tuple(float(fields[col[c]]) for c in ("frame", "time_s", *ANGLES))
                if not all(math.isfinite(v) for v in vals):
                    raise AppError(ExitCode.INPUT_UNREADABLE,
                                   f"not an asgapp poses CSV (line {reader.line_num}: a value "
                                   f"is not finite): {path}")
                acc.setdefault(int(fields[col["face_id"]]), []).append(vals)
    except (UnicodeDecodeError, ValueError, csv.Error) as e:
        raise AppError(ExitCode.INPUT_UNREADABLE, f"not an asgapp poses CSV ({e}): {path}") from e
    except OSError as e:
        raise AppError(ExitCode.INPUT_UNREADABLE,
                       f"cannot read {path}: {e.strerror or e}") from e
    out = {}
    for fid, rows in sorted(acc.items()):
        a = np.asarray(rows)
        out[fid] = {"frame": a[:, 0], "t": a[:, 1], "yaw": a[:, 2], "pitch": a[:, 3],
                    "roll": a[:, 4]}
    return out


def _nice_step(span: float, n: int = 6) -> float:
    raw = max(span, 1e-9) / n
    mag = 10 ** math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if m * mag >= raw:
            return m * mag
    return 10 * mag


def render(series: dict[int, dict[str, np.ndarray]], width: int = 1200,
           panel_h: int = 260) -> np.ndarray:
    """The plot as a ``(H, W, 3)`` BGR image."""
    left, right, top, gap, bottom = 70, 20, 30, 30, 45
    pw = width - left - right
    # The legend wraps: as many entries a row as fit, the top margin grows by a row each.
    per_row = max(1, (pw - 120) // LEGEND_W)
    rows = max(1, math.ceil(len(series) / per_row))
    top += LEGEND_ROW_H * (rows - 1)
    H = top + 3 * panel_h + 2 * gap + bottom
    img = np.full((H, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    # Time axis: frame times, or frame numbers when every time is 0 (image lists).
    use_t = any(np.any(s["t"] != 0) for s in series.values())
    xs = [s["t"] if use_t else s["frame"] for s in series.values()]
    x_lo = min((float(x.min()) for x in xs), default=0.0)
    x_hi = max((float(x.max()) for x in xs), default=1.0)
    if x_hi <= x_lo:
        x_hi = x_lo + 1.0

    def px(x: np.ndarray) -> np.ndarray:
        return left + (x - x_lo) / (x_hi - x_lo) * pw

    for p, name in enumerate(ANGLES):
        y0 = top + p * (panel_h + gap)
        vals = [s[name] for s in series.values()]
        lo = min((float(v.min()) for v in vals), default=-10.0)
        hi = max((float(v.max()) for v in vals), default=10.0)
        lo, hi = min(lo, -10.0), max(hi, 10.0)
        step = _nice_step(hi - lo, 5)
        lo, hi = math.floor(lo / step) * step, math.ceil(hi / step) * step

        def py(v: np.ndarray, y0: int = y0, lo: float = lo, hi: float = hi) -> np.ndarray:
            return y0 + (hi - v) / (hi - lo) * panel_h

        cv2.rectangle(img, (left, y0), (left + pw, y0 + panel_h), (0, 0, 0), 1)
        v = lo
        while v <= hi + 1e-9:
            yy = int(round(float(py(np.array(v)))))
            cv2.line(img, (left, yy), (left + pw, yy), (225, 225, 225) if v else (150, 150, 150),
                     1)
            cv2.putText(img, f"{v:g}", (5, yy + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
            v += step
        cv2.putText(img, f"{name} (deg)", (left + 5, y0 - 8), font, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
        for k, (fid, s) in enumerate(series.items()):
            color = color_for(k)
            x = px(s["t"] if use_t else s["frame"])
            y = py(s[name])
            # Break the line where frames are missing (face not seen).
            breaks = np.nonzero(np.diff(s["frame"]) > 1.5)[0] + 1
            for seg_x, seg_y in zip(np.split(x, breaks), np.split(y, breaks), strict=True):
                pts = np.stack([seg_x, seg_y], 1).round().astype(np.int32)
                if len(pts) == 1:
                    cv2.circle(img, tuple(int(c) for c in pts[0]), 2, color, -1)
                else:
                    cv2.polylines(img, [pts], False, color, 1, cv2.LINE_AA)
            if p == 0:
                row, col = divmod(k, per_row)
                cv2.putText(img, f"face {fid}", (left + pw - LEGEND_W * (col + 1),
                                                 y0 - 8 - LEGEND_ROW_H * (rows - 1 - row)),
                            font, 0.45, color, 1, cv2.LINE_AA)
    ybase = top + 3 * panel_h + 2 * gap  # bottom of the last panel
    step = _nice_step(x_hi - x_lo, 10)
    v = math.ceil(x_lo / step) * step
    while v <= x_hi + 1e-9:
        xx = int(round(float(px(np.array(v)))))
        cv2.line(img, (xx, ybase), (xx, ybase + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{v:g}", (xx - 10, ybase + 20), font, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
        v += step
    cv2.putText(img, "time (s)" if use_t else "frame", (left + pw // 2 - 30, H - 8), font, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    if not series:
        cv2.putText(img, "no face in this file", (left + 20, top + 40), font, 0.8, (0, 0, 200),
                    2, cv2.LINE_AA)
    return img


def plot_csv(csv_path: str | Path, out_path: str | Path) -> int:
    """Render ``csv_path`` to the PNG ``out_path`` atomically. Returns the number of faces."""
    series = load_series(csv_path)
    check_outputs([csv_path], [out_path])
    img = render(series)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise AppError(ExitCode.INTERNAL, "PNG encoding failed")
    out = reserve_output(out_path, suffix=".png")
    try:
        with out, out.open("wb") as fh:
            fh.write(buf.tobytes())
    except OSError as e:
        raise write_error(out_path, e) from e
    return len(series)


