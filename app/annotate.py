"""Annotated video sink: box, head axes, angles and id drawn on every frame.

The axes are the columns of ``geometry.to_camera_orientation(R)`` (the head's left, down
and forward directions in the camera frame), drawn orthographically from the box centre.
Labels are placed where they overlap no label drawn before them (crowds). Written
atomically like the CSV, with the first codec of ``CODECS`` that this OpenCV can write:
H.264 (``avc1``) in ``.mp4`` / ``.mov`` where the build has an H.264 encoder (Debian's
FFmpeg does; pip's opencv-python-headless does not, and falls back to ``mp4v``, which
browsers do not play), VP9 in ``.webm`` (browsers play it), MJPG in ``.avi`` / ``.mkv``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from asgpose import geometry

from .errors import AppError, ExitCode
from .results import FrameResult
from .sinks import Sink, reserve_output, write_error

#: Per extension, the codecs to try in order (the first the OpenCV build can write wins).
CODECS = {".mp4": ("avc1", "mp4v"), ".mov": ("avc1", "mp4v"), ".webm": ("VP90", "VP80"),
          ".avi": ("MJPG",), ".mkv": ("MJPG",)}
#: BGR colours of the drawn axes: left red, down green, forward blue.
AXIS_COLORS = ((0, 0, 255), (0, 200, 0), (255, 80, 0))


def _label_origin(x0: float, y0: float, y1: float, size: tuple[int, int], baseline: int,
                  taken: list[tuple[int, int, int, int]], shape: tuple[int, ...]
                  ) -> tuple[int, int]:
    """Where a label of ``size`` goes: above the box, else below it, else stacked upward,
    the first place that overlaps no label in ``taken`` (then taken)."""
    tw, th = size
    h, w = shape[:2]
    x = min(max(0, int(round(x0))), max(0, w - tw))
    above = max(th + 2, int(round(y0)) - 6)
    below = min(h - baseline - 2, int(round(y1)) + th + 6)
    candidates = [above, below] + [above - k * (th + baseline + 4) for k in range(1, 8)]
    for y in candidates:
        rect = (x, y - th - 2, x + tw, y + baseline + 2)
        if y - th >= 0 and not any(rect[0] < r[2] and r[0] < rect[2] and rect[1] < r[3]
                                   and r[1] < rect[3] for r in taken):
            taken.append(rect)
            return x, y
    taken.append((x, above - th - 2, x + tw, above + baseline + 2))
    return x, above


def draw(image: np.ndarray, res: FrameResult) -> np.ndarray:
    """Draw ``res`` on a copy of ``image`` (BGR)."""
    out = image.copy()
    h = out.shape[0]
    thick = max(1, int(round(h / 360)))
    taken: list[tuple[int, int, int, int]] = []
    scale = max(0.4, h / 900)
    for k in range(len(res)):
        x0, y0, x1, y1 = (float(v) for v in res.boxes[k])
        cv2.rectangle(out, (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1))),
                      (0, 255, 255), thick, cv2.LINE_AA)
        if res.landmarks is not None:
            for px, py in np.asarray(res.landmarks[k]).reshape(5, 2):
                if np.isfinite(px) and np.isfinite(py):
                    cv2.circle(out, (int(round(px)), int(round(py))), thick + 1, (0, 255, 255),
                               -1, cv2.LINE_AA)
        Q = geometry.to_camera_orientation(res.R[k])
        # Forward is minus the "back of the head" column.
        axes = (Q[:, 0], Q[:, 1], -Q[:, 2])
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        length = 0.6 * max(x1 - x0, y1 - y0)
        for axis, color in zip(axes, AXIS_COLORS, strict=True):
            end = c + length * axis[:2]
            cv2.arrowedLine(out, (int(round(c[0])), int(round(c[1]))),
                            (int(round(end[0])), int(round(end[1]))), color, thick + 1,
                            cv2.LINE_AA, tipLength=0.15)
        pitch, yaw, roll = (float(v) for v in res.euler_deg[k])
        label = f"#{int(res.face_ids[k])} y{yaw:+.0f} p{pitch:+.0f} r{roll:+.0f}"
        size, baseline = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, thick + 2)
        org = _label_origin(x0, y0, y1, size, baseline, taken, out.shape)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2,
                    cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick,
                    cv2.LINE_AA)
    return out


def open_writer(path: str | Path, codecs: tuple[str, ...], fps: float,
                size: tuple[int, int]) -> tuple[cv2.VideoWriter | None, str]:
    """The first of ``codecs`` that opens a writer at ``path``: ``(writer, codec)``, or
    ``(None, "")`` when none does. OpenCV's complaints about the codecs it lacks are
    silenced: a fallback is not an error."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        for codec in codecs:
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, size)
            if writer.isOpened():
                return writer, codec
            writer.release()
    finally:
        cv2.utils.logging.setLogLevel(level)
    return None, ""


def frames_in(path: str | Path) -> int:
    """The frame count a video file declares (its header / index), -1 if it does not open."""
    cap = cv2.VideoCapture(str(path))
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else -1
    finally:
        cap.release()


class AnnotatedVideoSink(Sink):
    """Writes annotated frames; the writer opens on the first frame (its size).

    ``partial``: on an interruption, commit the finished frames (:class:`asgapp.sinks.Sink`).
    """

    needs_image = True

    def __init__(self, path: str | Path, fps: float, partial: bool = False) -> None:
        path = Path(path)
        ext = path.suffix.lower()
        if ext not in CODECS:
            raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                           f"annotated video must end in {', '.join(CODECS)}: {path}")
        self.path = path
        # The temporary file keeps the extension: OpenCV picks the container by it.
        self.staged = reserve_output(path, suffix=ext)
        self.staged.close_fd()
        self.partial = partial
        self.codecs = CODECS[ext]
        #: The codec written (set when the first frame opens the writer).
        self.codec = ""
        self.fps = float(fps) if fps > 0 else 30.0
        self.writer: cv2.VideoWriter | None = None
        self.frames = 0
        self._done = False

    def write(self, res: FrameResult) -> None:
        if res.image is None:
            return
        if self.writer is None:
            h, w = res.image.shape[:2]
            self.writer, self.codec = open_writer(self.staged.tmp, self.codecs, self.fps, (w, h))
            if self.writer is None:
                raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                               f"cannot write video {self.path} (this OpenCV writes none of "
                               f"{', '.join(self.codecs)})")
            self.size = (w, h)
        img = draw(res.image, res)
        if (img.shape[1], img.shape[0]) != self.size:
            # Folder sources may change resolution between recordings.
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        self.writer.write(img)
        self.frames += 1

    def close(self) -> None:
        if self._done:
            return
        self._done = True
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        if self.frames == 0:
            self.abort()
            return
        # OpenCV's writers ignore failed writes (a full disk): a file that does not read back
        # with the frames written is not committed. One frame of slack: containers without a
        # frame count (.mkv) declare one from the duration.
        if frames_in(self.staged.tmp) < max(1, self.frames - 1):
            self.abort()
            raise AppError(ExitCode.OUTPUT_UNWRITABLE,
                           f"cannot write video {self.path}: the file is incomplete (disk full?)")
        try:
            self.staged.commit()
        except OSError as e:
            raise write_error(self.path, e) from e

    def abort(self) -> None:
        self._done = True
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        self.staged.discard()
