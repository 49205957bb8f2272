"""Frame sources: video file, folder of recordings, image files, webcam, RTSP/HTTP stream.

A source is an iterable of :class:`Frame`. Files yield every frame in order (``frame`` =
decode index, ``time_s`` = the container's presentation time of the frame, so variable frame
rate video gets its true times: :func:`frame_time`); live sources (camera, stream) keep only
the newest frame and drop stale ones, so ``frame`` counts captured frames and may jump, and
``time_s`` is the capture time since the source opened. Nothing is accumulated: memory stays flat.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import AppError, ExitCode
from .prefetch import iter_ahead

# FFmpeg prints decoder complaints straight to stderr; the runtime reports its own one-line
# errors instead. Read by OpenCV when it opens the first capture.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv",
                    ".flv", ".ts", ".mts", ".m2ts", ".3gp", ".ogv")
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")
LIVE_SCHEMES = ("rtsp", "rtsps", "rtmp", "udp", "tcp", "srt", "http", "https")
#: Frame rate assumed when a file does not declare a usable one.
FALLBACK_FPS = 30.0
#: A file that decodes fewer than ``header - max(TRUNCATION_SLACK, TRUNCATION_FRACTION *
#: header)`` frames is reported as truncated (containers often over-count by a few).
TRUNCATION_SLACK = 3
TRUNCATION_FRACTION = 0.05


@dataclass
class Frame:
    """One decoded frame: ``image`` ``(H, W, 3)`` uint8 BGR."""

    index: int
    time_s: float
    image: np.ndarray
    #: Which file it came from (folder sources); empty otherwise.
    origin: str = ""


def check_input(path: Path) -> None:
    """INPUT_UNREADABLE unless ``path`` exists and can be read (a folder: listed)."""
    if not path.exists():
        raise AppError(ExitCode.INPUT_UNREADABLE, f"input not found: {path}")
    # A folder is read by listing it: that needs search permission too.
    if not os.access(path, os.R_OK | (os.X_OK if path.is_dir() else 0)):
        raise AppError(ExitCode.INPUT_UNREADABLE, f"input not readable: {path}")


def frame_time(pos_msec: float, previous: float | None, step: float) -> float:
    """A file frame's time in seconds from the start of its stream (``docs/PIPELINE.md`` §1).

    ``pos_msec``: ``CAP_PROP_POS_MSEC`` read right after the frame was decoded, the frame's
    presentation timestamp relative to the stream's start. ``frame / fps`` is wrong as soon as
    the rate changes within a file (phone recordings, screen captures). A timestamp that is
    missing (not finite, negative; Debian's OpenCV 4.6 reports 0 for the frames a decoder
    hands out after the last packet) or does not increase gives ``previous + step`` instead
    (0 for the first frame), so times always increase. ``step``: the interval between the two
    frames before (``1 / fps`` until there are two), so a gap extends the current rate.
    """
    t = pos_msec / 1000.0
    if math.isfinite(t) and t >= 0 and (previous is None or t > previous):
        return t
    return 0.0 if previous is None else previous + step


def as_bgr(img: np.ndarray) -> np.ndarray:
    """8-bit BGR from grey, BGRA or BGR (returned as it is)."""
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


class VideoFile:
    """Every frame of one video file, in order."""

    live = False

    def __init__(self, path: str | Path, first_index: int = 0, time_offset: float = 0.0,
                 url: str | None = None) -> None:
        if url is not None:
            # A video file served over HTTP: no local checks, opened through FFmpeg.
            self.path = Path(url.split("?")[0].rsplit("/", 1)[-1] or "stream")
            cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
            if not cap.isOpened():
                cap.release()
                raise AppError(ExitCode.INPUT_UNREADABLE, f"cannot open {url}")
        else:
            self.path = Path(path)
            check_input(self.path)
            if self.path.is_dir():
                raise AppError(ExitCode.INPUT_UNREADABLE, f"not a video file: {self.path}")
            if self.path.stat().st_size == 0:
                raise AppError(ExitCode.INPUT_UNREADABLE,
                               f"not a video (empty file): {self.path}")
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                cap.release()
                raise AppError(ExitCode.INPUT_UNREADABLE,
                               f"not a readable video (cannot open or corrupt header): "
                               f"{self.path}")
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and 0 < fps < 1000 else FALLBACK_FPS
        count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self.header_frames = int(count) if np.isfinite(count) and count > 0 else 0
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._cap = cap
        self.first_index = first_index
        self.time_offset = time_offset
        self.frames_read = 0
        #: The time of the last frame read, seconds from this file's start (None before any),
        #: and the interval before it (``1 / fps`` until two frames were read).
        self.last_time: float | None = None
        self.last_step = 1.0 / self.fps
        #: The local files read (outputs must not replace them); none for a URL.
        self.input_files = [] if url is not None else [self.path]

    def __len__(self) -> int:
        return self.header_frames

    def __iter__(self) -> Iterator[Frame]:
        cap = self._cap
        try:
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    break
                i = self.frames_read
                self.frames_read += 1
                t = frame_time(cap.get(cv2.CAP_PROP_POS_MSEC), self.last_time, self.last_step)
                if self.last_time is not None:
                    self.last_step = t - self.last_time
                self.last_time = t
                yield Frame(self.first_index + i, self.time_offset + self.last_time,
                            as_bgr(img), self.path.name)
        finally:
            cap.release()
        self.check_complete()

    def close(self) -> None:
        """Release the decoder (iterating to the end does too)."""
        self._cap.release()

    def end_time(self) -> float:
        """Where the next file of a folder starts: one frame after this one's last (the
        interval before the last frame)."""
        return 0.0 if self.last_time is None else self.last_time + self.last_step

    def check_complete(self) -> None:
        """Raise for zero decoded frames or a decode that stopped well short of the header."""
        n, h = self.frames_read, self.header_frames
        if n == 0:
            if h > 0:
                raise AppError(ExitCode.INPUT_CORRUPT,
                               f"corrupt video: no frame decodes (header says {h}): {self.path}")
            raise AppError(ExitCode.INPUT_EMPTY, f"video has zero frames: {self.path}")
        if h > 0 and n < h - max(TRUNCATION_SLACK, TRUNCATION_FRACTION * h):
            raise AppError(ExitCode.INPUT_CORRUPT,
                           f"corrupt or truncated video: decoded {n} of {h} frames: {self.path}")


class VideoFolder:
    """The video files of a folder, sorted by name, as one stream (consecutive recordings).

    Frame numbers and times continue across files: a file starts one frame after the previous
    file's last (:meth:`VideoFile.end_time`).
    """

    live = False

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        check_input(self.folder)
        self.files = sorted(p for p in self.folder.iterdir()
                            if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
        if not self.files:
            raise AppError(ExitCode.INPUT_UNREADABLE, f"no video files in folder: {self.folder}")
        self.input_files = list(self.files)
        # Open (validate) the first eagerly so that errors surface before any output.
        self._first = VideoFile(self.files[0])
        self.fps = self._first.fps
        self.width, self.height = self._first.width, self._first.height

    def __len__(self) -> int:
        return 0

    def close(self) -> None:
        self._first.close()

    def __iter__(self) -> Iterator[Frame]:
        index, t = 0, 0.0
        for k, p in enumerate(self.files):
            v = self._first if k == 0 else VideoFile(p, index, t)
            yield from v
            index += v.frames_read
            t += v.end_time()


class ImageFiles:
    """Still images as frames ``0, 1, ...`` (``time_s`` = 0); ``origin`` = the file name."""

    live = False
    fps = 1.0

    def __init__(self, paths: list[str | Path]) -> None:
        self.paths = [Path(p) for p in paths]
        self.input_files = list(self.paths)
        if not self.paths:
            raise AppError(ExitCode.INPUT_UNREADABLE, "no image given")
        for p in self.paths:
            check_input(p)
            if p.is_dir():
                raise AppError(ExitCode.INPUT_UNREADABLE, f"not an image file: {p}")

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        for i, p in enumerate(self.paths):
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                raise AppError(ExitCode.INPUT_UNREADABLE, f"not a readable image: {p}")
            yield Frame(i, 0.0, img, str(p))


class LiveCapture:
    """Camera index or network stream. A grabber thread keeps only the newest frame."""

    live = True
    input_files: list[Path] = []

    def __init__(self, target: int | str, open_timeout_s: float = 10.0) -> None:
        self.target = target
        if isinstance(target, int):
            cap = cv2.VideoCapture(target)
        else:
            cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG)
        what = f"camera {target}" if isinstance(target, int) else f"stream {target}"
        if not cap.isOpened():
            cap.release()
            raise AppError(ExitCode.INPUT_UNREADABLE, f"cannot open {what}")
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and 0 < fps < 1000 else FALLBACK_FPS
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._cap = cap
        self._what = what
        self._latest: Frame | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._ended = False
        self._t0 = time.monotonic()
        self.dropped = 0
        self._thread = threading.Thread(target=self._grab, daemon=True)
        self._thread.start()
        self._open_timeout_s = open_timeout_s

    def __len__(self) -> int:
        return 0

    def _grab(self) -> None:
        n = 0
        while not self._stop.is_set():
            ok, img = self._cap.read()
            if not ok or img is None:
                break
            with self._cond:
                if self._latest is not None:
                    self.dropped += 1
                self._latest = Frame(n, time.monotonic() - self._t0, as_bgr(img))
                self._cond.notify()
            n += 1
        with self._cond:
            self._ended = True
            self._cond.notify()

    def __iter__(self) -> Iterator[Frame]:
        got_any = False
        try:
            while True:
                with self._cond:
                    deadline = time.monotonic() + self._open_timeout_s
                    while self._latest is None and not self._ended:
                        left = deadline - time.monotonic()
                        if not got_any and left <= 0:
                            raise AppError(ExitCode.INPUT_UNREADABLE,
                                           f"no frame from {self._what}")
                        self._cond.wait(timeout=max(0.05, left) if not got_any else 0.5)
                    if self._latest is None:
                        break
                    frame, self._latest = self._latest, None
                got_any = True
                yield frame
        finally:
            self.close()
        if not got_any:
            raise AppError(ExitCode.INPUT_EMPTY, f"no frame from {self._what}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()


class Prefetch:
    """Decode ahead in a thread (OpenCV releases the GIL) through a bounded queue."""

    def __init__(self, source, depth: int = 4) -> None:
        self.source = source
        self.depth = depth
        for k in ("fps", "width", "height", "live", "input_files"):
            if hasattr(source, k):
                setattr(self, k, getattr(source, k))

    def __len__(self) -> int:
        return len(self.source)

    def __iter__(self) -> Iterator[Frame]:
        return iter_ahead(self.source, depth=self.depth)

    def close(self) -> None:
        close = getattr(self.source, "close", None)
        if close is not None:
            close()


def parse_url(text: str) -> str | None:
    """The scheme of ``text`` if it looks like a URL (``scheme://...``), else None."""
    if "://" not in text:
        return None
    scheme = text.split("://", 1)[0].lower()
    return scheme if scheme.isalnum() or all(c.isalnum() or c in "+-." for c in scheme) else None


def open_source(spec: str | int | list[str], prefetch: bool = True):
    """A source for a CLI argument: camera index (int), URL, folder, video, or image list."""
    if isinstance(spec, int):
        return LiveCapture(spec)
    if isinstance(spec, list):
        return ImageFiles(spec)
    scheme = parse_url(spec)
    if scheme is not None:
        if scheme not in LIVE_SCHEMES and scheme != "file":
            raise AppError(ExitCode.UNSUPPORTED_URL,
                           f"unsupported URL scheme '{scheme}://' (supported: "
                           f"{', '.join(s + '://' for s in LIVE_SCHEMES)}, file://)")
        if scheme == "file":
            spec = spec[len("file://"):]
        elif scheme in ("http", "https") and Path(spec.split("?")[0]).suffix.lower() in \
                VIDEO_EXTENSIONS:
            # A video file served over HTTP: every frame, in order.
            src = VideoFile(spec, url=spec)
            return Prefetch(src) if prefetch else src
        else:
            return LiveCapture(spec)
    path = Path(spec)
    check_input(path)
    if path.is_dir():
        src = VideoFolder(path)
    elif path.suffix.lower() in IMAGE_EXTENSIONS:
        return ImageFiles([path])
    else:
        src = VideoFile(path)
    return Prefetch(src) if prefetch else src

