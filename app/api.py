"""The Python API: head poses of a still image, of a video, or of your own frames.

    import asgapp

    for face in asgapp.estimate("photo.jpg"):           # a still: faces, best score first
        print(face.yaw, face.pitch, face.roll, face.position)

    with asgapp.open_video("drive.mp4", smooth=True) as video:
        for frame in video:                             # tracked: face_id, container times
            print(frame.index, frame.time_s, [f.face_id for f in frame])

    head_pose = asgapp.HeadPose(provider="cpu")          # the sessions, loaded once
    tracker = head_pose.tracker(smooth=True)
    frame = tracker.track(image_bgr, t=seconds)          # your own frames, one call each

Everything runs through the same parts as the ``asgapp`` command (``asgapp.pipeline``), so
the API's numbers are the CSV's. Failures raise :class:`asgapp.errors.AppError`, whose
``code`` is the command's exit code and whose message is one line.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np

from asgpose import geometry

from .camera import (
    DEFAULT_FOV_DEG,
    focal_from_fov,
    head_position,
    head_position_pnp,
    ray_rotation,
)
from .detector import DET_SIZE, MIN_FACE, SCORE_THRESHOLD
from .errors import AppError, ExitCode
from .ortsession import DEFAULT_OPT_LEVEL
from .pipeline import Pipeline, Stats
from .results import FrameResult
from .roi import RoiSettings
from .runner import Options, build_parts, resolve_model, source_fps
from .sinks import LANDMARK_NAMES

#: Frame rate assumed by :meth:`Tracker.track` when it is given no times.
TRACK_FPS = 30.0

#: ``roi=`` of :meth:`HeadPose.tracker` and :meth:`HeadPose.open_video`.
RoiArg = RoiSettings | bool | None


def roi_settings(roi: RoiArg) -> RoiSettings | None:
    """``roi=`` -> checked settings (True: the defaults) or None (off); a bad value raises
    AppError, code 2."""
    if roi is None or roi is False:
        return None
    if roi is True:
        return RoiSettings()
    _usage(isinstance(roi, RoiSettings), f"roi must be True, False, None or a RoiSettings, "
                                         f"not {roi!r}")
    return roi.check()


@dataclass(frozen=True, eq=False)
class Face:
    """One face: where it is, which way it looks.

    Angles in degrees, in the project's convention (``docs/CONVENTIONS.md``): ``yaw > 0``
    turns the nose toward the image's left, ``pitch > 0`` looks up, ``roll > 0`` tips the top
    of the head toward the image's right. ``R`` is the pose matrix, ``R = Rz(roll) Ry(yaw)
    Rx(pitch)``. ``box`` ``(4,)`` is the detector box x0, y0, x1, y1 in pixels, ``score`` the
    detector's score, ``landmarks`` ``(5, 2)`` its five points in pixels (``LANDMARK_NAMES``:
    the subject's right eye, left eye, nose tip, right and left mouth corners),
    ``position`` ``(3,)`` the estimated head position in metres in the camera frame (x right,
    y down, z forward; an estimate from the box height and an assumed adult face,
    ``asgapp.camera``, the CSV's ``pos_*``), ``position_pnp`` ``(3,)`` the same head centre
    from the five landmarks, the pose and an average adult five-point face
    (``camera.head_position_pnp``: nearer the truth across the line of sight, no nearer in
    depth; ``scripts/check_position.py``). ``confidence``: how sure the model is, in
    [0, 1]: a rank by the distributions' spread and |yaw| where the file carries quantile
    tables, else the mean resultant length (``docs/PIPELINE.md`` §4). ``face_id``: the
    track id in a video (stable while the face is tracked), None for a still image.
    """

    box: np.ndarray
    score: float
    yaw: float
    pitch: float
    roll: float
    R: np.ndarray
    confidence: float
    landmarks: np.ndarray
    position: np.ndarray
    face_id: int | None = None
    position_pnp: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    @property
    def x(self) -> float:
        return float(self.box[0])

    @property
    def y(self) -> float:
        return float(self.box[1])

    @property
    def w(self) -> float:
        return float(self.box[2] - self.box[0])

    @property
    def h(self) -> float:
        return float(self.box[3] - self.box[1])

    @property
    def angles(self) -> tuple[float, float, float]:
        """``(yaw, pitch, roll)`` in degrees, the CSV's order."""
        return self.yaw, self.pitch, self.roll

    def landmark(self, name: str) -> np.ndarray:
        """One of the five points by name (``reye``, ``leye``, ``nose``, ``rmouth``,
        ``lmouth``): ``(x, y)`` pixels."""
        if name not in LANDMARK_NAMES:
            raise KeyError(f"no landmark {name!r} (one of {', '.join(LANDMARK_NAMES)})")
        return self.landmarks[LANDMARK_NAMES.index(name)]

    @property
    def camera_orientation(self) -> np.ndarray:
        """``Q`` ``(3, 3)``: the head's left, down and back axes as columns, in the camera
        frame. ``R`` is the pose a crop of the face shows (``docs/CONVENTIONS.md``); a face
        off the optical axis is seen along its ray, so ``Q`` is
        ``geometry.to_camera_orientation(R)`` turned from the optical axis onto the ray to
        ``position`` (``camera.ray_rotation``; not turned where ``position`` is unknown)."""
        Q = geometry.to_camera_orientation(self.R)
        if not np.isfinite(self.position).all() or self.position[2] <= 0:
            return Q
        return ray_rotation(self.position)[0] @ Q

    @property
    def transform(self) -> np.ndarray:
        """``(4, 4)`` head-to-camera transform ``[[Q, position], [0, 0, 0, 1]]``: maps a point
        of a head model in OpenCV axes (metres, x the subject's left, y down, z into the head,
        origin at the head) into the camera frame, as MediaPipe's facial transformation
        matrix does in its own axes."""
        T = np.eye(4)
        T[:3, :3] = self.camera_orientation
        T[:3, 3] = self.position
        return T


@dataclass(eq=False)
class PoseFrame:
    """The faces of one frame, ordered by ``face_id``; iterate it, index it, ``len`` it.

    ``index``: the frame number (decode order); ``time_s``: its time in seconds (video files:
    the container's timestamp; cameras and streams: since the source opened); ``image``:
    the decoded BGR frame; ``origin``: the file it came from (folders of recordings).
    """

    index: int
    time_s: float
    faces: list[Face]
    image: np.ndarray | None = None
    origin: str = ""
    _result: FrameResult | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.faces)

    def __iter__(self) -> Iterator[Face]:
        return iter(self.faces)

    def __getitem__(self, k: int) -> Face:
        return self.faces[k]

    def draw(self, image: np.ndarray | None = None) -> np.ndarray:
        """A copy of ``image`` (default: this frame's) with the boxes, axes, landmarks and
        labels the annotated video shows."""
        from .annotate import draw

        img = self.image if image is None else image
        if img is None or self._result is None:
            raise AppError(ExitCode.INPUT_UNREADABLE, "no image to draw on")
        return draw(img, self._result)


def _faces(res: FrameResult, tracked: bool) -> list[Face]:
    """``res`` -> its faces (``position_pnp`` NaN where ``res`` has none: :func:`_with_pnp`
    fills it in)."""
    out = []
    for k in range(len(res)):
        pitch, yaw, roll = (float(v) for v in res.euler_deg[k])
        lm = (np.full((5, 2), np.nan) if res.landmarks is None
              else np.array(res.landmarks[k], np.float64))
        pos = (np.full(3, np.nan) if res.position is None
               else np.array(res.position[k], np.float64))
        pnp = (np.full(3, np.nan) if res.position_pnp is None
               else np.array(res.position_pnp[k], np.float64))
        out.append(Face(box=np.array(res.boxes[k], np.float64), score=float(res.det_scores[k]),
                        yaw=yaw, pitch=pitch, roll=roll, R=np.array(res.R[k], np.float64),
                        confidence=float(res.confidence[k]), landmarks=lm, position=pos,
                        face_id=int(res.face_ids[k]) if tracked else None,
                        position_pnp=pnp))
    return out


def _with_pnp(res: FrameResult, width: int, height: int, focal_px: float) -> FrameResult:
    """``res`` with ``position_pnp`` from its landmarks and ``R`` where the pipeline left it
    None (the pose of the frame as reported: smoothed when smoothing is on)."""
    if res.position_pnp is None and res.landmarks is not None:
        res.position_pnp = head_position_pnp(res.landmarks, res.R, width, height, focal_px)
    return res


def _pose_frame(res: FrameResult, image: np.ndarray | None, head_pose: HeadPose) -> PoseFrame:
    if image is not None:
        h, w = image.shape[:2]
        res = _with_pnp(res, w, h, head_pose.focal(w))
    return PoseFrame(int(res.index), float(res.time_s), _faces(res, True), image, res.origin,
                     res)


def as_image(image: np.ndarray | str | Path) -> np.ndarray:
    """A BGR ``uint8`` ``(H, W, 3)`` frame from an array (grey and BGRA are converted) or an
    image file; INPUT_UNREADABLE otherwise."""
    import cv2

    from .sources import as_bgr, check_input

    if isinstance(image, str | Path):
        path = Path(image)
        check_input(path)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise AppError(ExitCode.INPUT_UNREADABLE, f"not a readable image: {path}")
        return img
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and
                                                           img.shape[2] not in (1, 3, 4)):
        raise AppError(ExitCode.INPUT_UNREADABLE,
                       f"an image must be a uint8 array (H, W), (H, W, 3) BGR or (H, W, 4) "
                       f"BGRA, not {img.dtype} {img.shape}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if min(img.shape[:2]) < 1:
        raise AppError(ExitCode.INPUT_UNREADABLE, f"empty image {img.shape}")
    return np.ascontiguousarray(as_bgr(img))


def _usage(ok: bool, message: str) -> None:
    if not ok:
        raise AppError(ExitCode.USAGE, message)


class HeadPose:
    """The face detector and the pose model, loaded once (the slow part); then
    :meth:`estimate` for stills, :meth:`tracker` for your own frames, :meth:`open_video` for
    files, folders, cameras and streams.

    ``model``: a pose model ``.onnx`` (None: the shipped one). ``provider``: onnxruntime
    execution providers, e.g. ``"cuda"`` or ``"CUDAExecutionProvider,cpu"`` (None: the CPU;
    one that this onnxruntime lacks raises AppError, code 2). ``focal_px``: the camera's focal
    length in pixels, for ``Face.position`` (None: from ``fov_deg``, the horizontal field of
    view). ``opt_level`` (``--ort-opt-level``) and ``spinning`` (``--spinning``): the
    onnxruntime session options of both models. ``precision`` (``--precision``): which shipped
    file runs without ``model`` (``runner.resolve_model``: ``auto`` takes the int8 copy on CPUs
    with an int8 dot product, as ``asgapp`` does). The rest are the command's options of the
    same names.
    """

    def __init__(self, model: str | Path | None = None, *, provider: str | None = None,
                 threads: int = 0, det_size: int = DET_SIZE, max_faces: int = 0,
                 flip_average: bool | None = None, focal_px: float | None = None,
                 fov_deg: float = DEFAULT_FOV_DEG, score_threshold: float = SCORE_THRESHOLD,
                 min_face: float = MIN_FACE, opt_level: str = DEFAULT_OPT_LEVEL,
                 spinning: bool | None = None, precision: str = "auto") -> None:
        _usage(det_size >= 32, f"det_size must be >= 32, not {det_size}")
        _usage(max_faces >= 0, f"max_faces must be >= 0, not {max_faces}")
        _usage(threads >= 0, f"threads must be >= 0, not {threads}")
        _usage(focal_px is None or focal_px > 0, f"focal_px must be > 0, not {focal_px}")
        _usage(0 < fov_deg < 180, f"fov_deg must be in (0, 180), not {fov_deg}")
        self.options = Options(model=resolve_model(model, precision, provider),
                               det_size=det_size, threads=threads,
                               max_faces=max_faces, flip_average=flip_average,
                               min_face=min_face, score_threshold=score_threshold,
                               provider=provider, focal_px=focal_px, fov_deg=fov_deg,
                               opt_level=opt_level, spinning=spinning)
        self.detector, self.estimator = build_parts(self.options)

    def focal(self, width: int) -> float:
        """The focal length in pixels used for an image ``width`` pixels wide."""
        o = self.options
        return o.focal_px if o.focal_px is not None else focal_from_fov(width, o.fov_deg)

    def estimate(self, image: np.ndarray | str | Path) -> list[Face]:
        """The faces of one still image (BGR array or file), best detector score first, with
        ``face_id`` None."""
        img = as_image(image)
        det = self.detector(img)
        if self.options.max_faces > 0:
            det = det.take(slice(0, self.options.max_faces))
        poses = self.estimator(img, det.boxes)
        h, w = img.shape[:2]
        res = FrameResult(0, 0.0, np.arange(len(det)), det.boxes, det.scores, poses.R,
                          poses.euler_deg, poses.confidence, None, "", det.landmarks,
                          head_position(det.boxes, w, h, self.focal(w)))
        return _faces(_with_pnp(res, w, h, self.focal(w)), tracked=False)

    __call__ = estimate

    def _pipeline(self, smooth: bool, every: int, fps: float, detect_ahead: bool,
                  roi: RoiArg = None) -> Pipeline:
        from .smoothing import TrackSmoother
        from .tracker import IoUTracker

        _usage(every >= 1, f"every must be >= 1, not {every}")
        o = self.options
        return Pipeline(self.detector, self.estimator, IoUTracker(),
                        TrackSmoother(fps=fps) if smooth else None, (),
                        max_faces=o.max_faces, detect_every=every, detect_ahead=detect_ahead,
                        focal_px=o.focal_px, fov_deg=o.fov_deg, roi=roi_settings(roi))

    def tracker(self, smooth: bool = False, every: int = 1, fps: float = TRACK_FPS,
                roi: RoiArg = None) -> Tracker:
        """A :class:`Tracker` for frames you decode yourself (sharing these sessions).
        ``roi``: detection on a budget (``--roi-detection``): True for the defaults, a
        :class:`asgapp.roi.RoiSettings`, or None / False (off)."""
        return Tracker(self, smooth, every, fps, roi)

    def open_video(self, source: str | Path | int, smooth: bool = False, every: int = 1,
                   roi: RoiArg = None) -> Video:
        """A :class:`Video`: a file, a folder of recordings, a URL, or a camera index;
        ``roi`` as for :meth:`tracker`."""
        return Video(self, source, smooth, every, roi)


class Tracker:
    """Tracked, optionally smoothed poses of frames you pass one at a time:
    ``tracker.track(image, t)`` -> :class:`PoseFrame` with ``face_id`` per face.

    ``t``: the frame's time in seconds (the smoother uses it); None: ``n / fps`` for the
    n-th frame. ``every``: run the detector on every Nth frame (the others reuse the tracked
    boxes). ``roi``: detection on a budget (:meth:`HeadPose.tracker`). ``reset()`` forgets
    the tracks (a new video).
    """

    def __init__(self, head_pose: HeadPose, smooth: bool = False, every: int = 1,
                 fps: float = TRACK_FPS, roi: RoiArg = None) -> None:
        _usage(fps > 0, f"fps must be > 0, not {fps}")
        self._head_pose = head_pose
        self.smooth, self.every, self.fps = smooth, every, float(fps)
        self.roi = roi_settings(roi)
        self.reset()

    def reset(self) -> None:
        self._pipeline = self._head_pose._pipeline(self.smooth, self.every, self.fps, False,
                                                   self.roi)
        self._stats = Stats()

    def track(self, image: np.ndarray | str | Path, t: float | None = None) -> PoseFrame:
        from .sources import Frame

        img = as_image(image)
        n = self._stats.frames
        time_s = n / self.fps if t is None else float(t)
        res = self._pipeline.process(Frame(n, time_s, img), self._stats)
        self._stats.frames += 1
        self._stats.faces += len(res)
        return _pose_frame(res, img, self._head_pose)

    __call__ = track


class Video:
    """The tracked poses of every frame of a source, as :class:`PoseFrame`; a context
    manager (closing it releases the decoder) and an iterator.

    Opening checks the source (AppError with the command's exit code: 3 unreadable, 6 bad
    URL scheme); a file that turns out truncated or empty raises at its end (4, 5), after
    the frames that did decode. ``fps``: the frame rate the source declares.
    """

    def __init__(self, head_pose: HeadPose, source: str | Path | int, smooth: bool = False,
                 every: int = 1, roi: RoiArg = None) -> None:
        from .sources import open_source

        settings = roi_settings(roi)  # a bad value fails before the source opens
        self._head_pose = head_pose
        self.source = open_source(source if isinstance(source, int) else str(source))
        self.fps = source_fps(self.source)
        # The detector one frame ahead in a thread, as the command runs it (same results;
        # not with ROI detection, which needs the frame before's tracks).
        self._pipeline = head_pose._pipeline(smooth, every, self.fps, True, settings)
        # The pipeline keeps no image in its results unless a sink draws; the API hands each
        # frame's image to the caller.
        self._pipeline.keep_images = True
        self.stats = Stats()
        self._frames: Iterator[FrameResult] | None = None

    def __iter__(self) -> Iterator[PoseFrame]:
        if self._frames is not None:
            raise AppError(ExitCode.USAGE, "a Video is read once; open it again to re-read")
        self._frames = self._pipeline.frames(self.source, self.stats)
        for res in self._frames:
            yield _pose_frame(res, res.image, self._head_pose)

    def close(self) -> None:
        """Stop reading: the decoding thread ends and the decoder is released."""
        if self._frames is not None:
            self._frames.close()  # type: ignore[attr-defined]
        close = getattr(self.source, "close", None)
        if close is not None:
            close()

    def __enter__(self) -> Video:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


_shared: tuple[tuple, HeadPose] | None = None


def _head_pose(kwargs: dict) -> HeadPose:
    """One HeadPose per set of options, the last one kept: repeated ``estimate`` calls do
    not reload the models."""
    global _shared
    key = tuple(sorted((k, str(v)) for k, v in kwargs.items()))
    if _shared is None or _shared[0] != key:
        _shared = (key, HeadPose(**kwargs))
    return _shared[1]


def estimate(image: np.ndarray | str | Path, **options) -> list[Face]:
    """The faces of one still image: ``HeadPose(**options).estimate(image)``, the models
    loaded once for repeated calls with the same options."""
    return _head_pose(options).estimate(image)


def open_video(source: str | Path | int, *, smooth: bool = False, every: int = 1,
               roi: RoiArg = None, **options) -> Video:
    """``HeadPose(**options).open_video(source, smooth, every, roi)``: iterate it, ideally in
    a ``with`` block."""
    return _head_pose(options).open_video(source, smooth=smooth, every=every, roi=roi)
