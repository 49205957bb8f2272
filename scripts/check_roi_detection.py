"""Does ROI detection keep every face the full-frame detector finds? (issue #16)

For each video, asgapp's pipeline runs twice on the same sessions: the reference, the
full-frame detector on every frame (asgapp's default), and ROI detection (``--roi-*``,
``asgapp.roi``). A reference face is *missing* on a frame when no ROI-mode face of that frame
has IoU >= ``--iou`` with it (one-to-one, greedy by IoU: ``asgapp.tracker.greedy_match``).

Per video it prints the frames, the reference faces, the missing ones and the frames they are
on (the first few listed), the ROI faces the reference lacks, how well matched faces agree
(box IoU, largest angle difference: median and 95th percentile), the share of detection
frames ROI detection served, and the FPS of both modes (whole pipeline with pose, no
sinks; both modes detect and track one frame ahead in a thread, as ``asgapp video`` does).
Timings on a shared machine are noisy: compare, do not quote.

Exit status: 0 when every video is within ``--tolerance`` (the share of its frames that have
a missing face), 1 when one is not, asgapp's exit codes for bad inputs (one line), and 3 when
no video is found.

Usage:
    python scripts/check_roi_detection.py [VIDEO_OR_FOLDER ...] [--model M.onnx]
        [--frames N] [--tolerance 0.01] [--iou 0.5] [--roi-size 160] [--roi-scale 2]
        [--roi-full-every 10] [--roi-min-score 0.7] [--roi-max-tracks 1]
        [--roi-crowd-hold 300] [--det-size 640] [--every 1]
        [--threads 0] [--list 10]

Without inputs: every video under ``$ASGPOSE_SHARED/data/videos`` (default ``../shared``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("ASGPOSE_SHARED", REPO.parent / "shared"))
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")


@dataclass
class Frames:
    """One mode's output on one video: per frame the boxes ``(K, 4)`` and angles ``(K, 3)``."""

    boxes: list[np.ndarray] = field(default_factory=list)
    angles: list[np.ndarray] = field(default_factory=list)
    fps: float = 0.0
    roi_frames: int = 0
    detection_frames: int = 0


@dataclass
class Comparison:
    frames: int
    faces: int
    missing: int
    missing_frames: list[int]
    extra: int
    iou: np.ndarray
    angle_deg: np.ndarray

    @property
    def missing_share(self) -> float:
        return len(self.missing_frames) / self.frames if self.frames else 0.0


def find_videos(args: list[str]) -> list[Path]:
    roots = [Path(a) for a in args] or [SHARED / "data" / "videos"]
    out: list[Path] = []
    for r in roots:
        if r.is_dir():
            out += sorted(p for p in r.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES)
        else:
            out.append(r)
    return out


def run_mode(opts, parts, video: Path, frames: int) -> Frames:
    from asgapp import runner
    from asgapp.pipeline import Stats
    from asgapp.sources import open_source

    source = open_source(str(video))
    pipe = runner.make_pipeline(opts, parts, [], runner.source_fps(source))
    stats = Stats()
    out = Frames()
    t0 = time.perf_counter()
    # The limit is on the source, not the results: detection runs a frame ahead in a thread,
    # and frames it detected past the limit would count in the stats.
    results = pipe.frames(_first(source, frames), stats)
    try:
        for res in results:
            out.boxes.append(np.asarray(res.boxes, np.float64).reshape(-1, 4))
            # (pitch, yaw, roll) -> (yaw, pitch, roll), the CSV's order.
            out.angles.append(np.asarray(res.euler_deg, np.float64).reshape(-1, 3)[:, [1, 0, 2]])
    finally:
        results.close()
    wall = time.perf_counter() - t0
    out.fps = len(out.boxes) / wall if wall > 0 else 0.0
    out.roi_frames, out.detection_frames = stats.roi_frames, stats.detected_frames
    return out


def _first(source, n: int):
    """The first ``n`` frames of ``source`` (0: all), closing it when done."""
    try:
        yield from (islice(source, n) if n else source)
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()


def compare(ref: Frames, roi: Frames, iou_min: float) -> Comparison:
    from asgapp.detector import iou_matrix
    from asgapp.tracker import greedy_match

    n = min(len(ref.boxes), len(roi.boxes))
    faces = missing = extra = 0
    missing_frames: list[int] = []
    ious: list[float] = []
    angles: list[float] = []
    for f in range(n):
        a, b = ref.boxes[f], roi.boxes[f]
        iou = iou_matrix(a, b)
        pairs = greedy_match(iou, np.arange(len(a)), iou_min)
        faces += len(a)
        lost = len(a) - len(pairs)
        missing += lost
        extra += len(b) - len(pairs)
        if lost:
            missing_frames.append(f)
        for r, c in pairs:
            ious.append(float(iou[r, c]))
            d = np.abs(ref.angles[f][r] - roi.angles[f][c])
            angles.append(float(np.max(np.minimum(d, 360.0 - d))))
    return Comparison(n, faces, missing, missing_frames, extra, np.asarray(ious),
                      np.asarray(angles))


def _pct(x: np.ndarray, q: float) -> str:
    return f"{np.percentile(x, q):.3f}" if len(x) else "-"


def report(video: Path, ref: Frames, roi: Frames, c: Comparison, listed: int) -> str:
    where = ", ".join(map(str, c.missing_frames[:listed]))
    more = f" (+{len(c.missing_frames) - listed} more)" if len(c.missing_frames) > listed else ""
    return (f"{video}: {c.frames} frames, {c.faces} faces; missing {c.missing} faces on "
            f"{len(c.missing_frames)} frames ({100 * c.missing_share:.2f} %)"
            f"{': ' + where + more if where else ''}; extra {c.extra}; matched IoU median "
            f"{_pct(c.iou, 50)} p5 {_pct(c.iou, 5)}; angle diff median {_pct(c.angle_deg, 50)}"
            f" p95 {_pct(c.angle_deg, 95)} deg; ROI on {roi.roi_frames} of "
            f"{roi.detection_frames} detection frames; FPS full {ref.fps:.1f}, ROI "
            f"{roi.fps:.1f}")


def main(argv: list[str] | None = None) -> int:
    from asgapp.roi import RoiSettings

    d = RoiSettings()  # the runtime's defaults

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="*", help="videos or folders (default: the shared videos)")
    ap.add_argument("--model", type=Path, help="pose model (default: the shipped one)")
    ap.add_argument("--frames", type=int, default=0, help="first N frames per video (0: all)")
    ap.add_argument("--tolerance", type=float, default=0.01,
                    help="largest share of a video's frames with a missing face")
    ap.add_argument("--iou", type=float, default=0.5, help="IoU that matches two faces")
    ap.add_argument("--roi-size", type=int, default=d.size)
    ap.add_argument("--roi-scale", type=float, default=d.scale)
    ap.add_argument("--roi-full-every", type=int, default=d.full_every)
    ap.add_argument("--roi-min-score", type=float, default=d.min_score)
    ap.add_argument("--roi-max-tracks", type=int, default=d.max_tracks)
    ap.add_argument("--roi-crowd-hold", type=int, default=d.crowd_hold)
    ap.add_argument("--det-size", type=int, default=640)
    ap.add_argument("--every", type=int, default=1, help="detect every Nth frame (both modes)")
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime threads per model")
    ap.add_argument("--list", type=int, default=10, help="missing frames listed per video")
    a = ap.parse_args(argv)

    from dataclasses import replace

    from asgapp.errors import AppError, ExitCode
    from asgapp.runner import Options, build_parts, resolve_model

    try:
        videos = find_videos(a.inputs)
        if not videos:
            raise AppError(ExitCode.INPUT_UNREADABLE,
                           f"no video found in {', '.join(a.inputs) or str(SHARED)}")
        settings = RoiSettings(a.roi_size, a.roi_scale, a.roi_full_every, a.roi_min_score,
                               a.roi_max_tracks, a.roi_crowd_hold)
        full = Options(model=resolve_model(a.model), det_size=a.det_size, threads=a.threads,
                       every=a.every)
        roi = replace(full, roi=settings.check())
        parts = build_parts(full)  # one pair of sessions: the modes differ in the pipeline
        print(f"ROI {settings}; IoU >= {a.iou}; tolerance {a.tolerance:.2%} of frames; "
              f"load average {os.getloadavg()[0]:.2f}", flush=True)
        failed = []
        for v in videos:
            ref = run_mode(full, parts, v, a.frames)
            got = run_mode(roi, parts, v, a.frames)
            c = compare(ref, got, a.iou)
            print(report(v, ref, got, c, a.list), flush=True)
            if c.missing_share > a.tolerance:
                failed.append(v.name)
    except AppError as e:
        print(f"check_roi_detection: error: {e.message}", file=sys.stderr)
        return int(e.code)
    if failed:
        print(f"over the tolerance: {', '.join(failed)}")
        return 1
    print(f"all {len(videos)} videos within the tolerance")
    return 0


if __name__ == "__main__":
    sys.exit(main())
