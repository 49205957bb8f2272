"""The MediaPipe peer on a video, as one process: FaceMesh in video mode, then a pose per face.

    /work/mpvenv/bin/python scripts/peer_mediapipe_video.py VIDEO --canonical OBJ
        [--max-faces 1] [--max-frames N] [--print N] [--uniform-weights]

Every frame is read with cv2, converted to RGB and given to the legacy
``mediapipe.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=K)`` (video
mode: the mesh is tracked between frames, the detector runs when a face is lost). Each face's
468 landmarks are fitted with a rotation (Kabsch) to MediaPipe's canonical face model (the
OBJ: ``../shared/peers/mediapipe/canonical_face_model.obj``, not part of the project), which
gives the pose in the project's convention (``docs/CONVENTIONS.md``: R = I is the canonical
face looking at the camera). Nothing is written but one JSON line on stdout at the end
(frames, faces, the loop's seconds) and, with ``--print N``, the poses of the first N frames
on stderr. ``scripts/bench_realtime.py`` runs this as the peer of ``asgapp video``.

The fit: the landmarks are ``(x, y, z)`` normalised by the image width (x, z) and height (y),
y down and z away from the camera (FaceMesh's own axes), so ``(x W, y H, z W)`` is the face in
the camera frame C up to a scale and a shift (weak perspective). In the viewer frame
``V = D C`` (``D = diag(1, -1, -1)``) the landmarks are ``s R^T X + t`` of the canonical
points ``X`` (frame H: x the subject's left, y up, z out of the face; the convention of
``geometry``), so the rotation A that best takes the centred canonical points onto the
centred landmarks is ``R^T``. Weights as MediaPipe's own fit and the project's head frame
(``asgpose/synth/head_frame.py``): 1 at and above the nose base (vertex 2), 0.1 below, where
the jaw and lips move with expression; ``--uniform-weights``: all 1.

Needs numpy, cv2 and ``mediapipe`` (not a project dependency: a separate environment, e.g.
``python3.11 -m venv /work/mpvenv && /work/mpvenv/bin/pip install mediapipe==0.10.14
opencv-python-headless numpy``). The fit itself needs numpy only (tested by
``tests/test_bench_realtime.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # asgpose.geometry (numpy only) from the checkout
    sys.path.insert(0, str(REPO))

from asgpose.geometry import D, matrix_to_euler_deg  # noqa: E402

#: FaceMesh's landmark count without iris refinement: the canonical model's vertices.
N_LANDMARKS = 468
#: Canonical vertex of the nose base (subnasale); the weights change below it.
NOSE_BASE_ID = 2
#: Weight of the canonical points below the nose base.
LOWER_FACE_WEIGHT = 0.1


def read_canonical(path: str | Path) -> np.ndarray:
    """The canonical face's vertices, ``(468, 3)`` float64, in its OBJ's axes (H, cm).

    Raises FileNotFoundError when the file is absent, ValueError when it does not hold 468
    vertices."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"canonical face model not found: {path}")
    verts = []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(v) for v in line.split()[1:4]])
    can = np.asarray(verts, np.float64)
    if can.shape != (N_LANDMARKS, 3):
        raise ValueError(f"{path}: {len(verts)} vertices, expected MediaPipe's {N_LANDMARKS}")
    return can


def canonical_weights(canonical: np.ndarray, uniform: bool = False) -> np.ndarray:
    """``(468,)``: 1 at and above the nose base (y up), :data:`LOWER_FACE_WEIGHT` below."""
    c = np.asarray(canonical, np.float64)
    if uniform:
        return np.ones(len(c))
    return np.where(c[:, 1] >= c[NOSE_BASE_ID, 1], 1.0, LOWER_FACE_WEIGHT)


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The proper rotation A minimising ``sum_i w_i |A (src_i - mu_s) - s (dst_i - mu_d)|^2``.

    ``src``, ``dst``: ``(N, 3)`` corresponding points; ``weights``: ``(N,)`` >= 0 (uniform when
    None); ``mu``: the weighted centroids. The rotation does not depend on a scale between the
    two sets (so none is estimated). det(A) = +1: a reflection is not a pose. -> ``(3, 3)``.
    """
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    a = src - w @ src
    b = dst - w @ dst
    cov = (b * w[:, None]).T @ a  # sum_i w_i b_i a_i^T
    U, _, Vt = np.linalg.svd(cov)
    d = 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def landmarks_to_viewer(xyz: np.ndarray, width: int, height: int) -> np.ndarray:
    """FaceMesh's normalised ``(N, 3)`` landmarks of a ``width x height`` image -> the face in
    the viewer frame V (x right, y up, z toward the viewer), pixels."""
    xyz = np.asarray(xyz, np.float64)
    cam = xyz * np.array([width, height, width], np.float64)  # frame C: y down, z away
    return cam @ D  # D is diagonal: V = D C, row by row


def pose_from_landmarks(xyz: np.ndarray, width: int, height: int, canonical: np.ndarray,
                        weights: np.ndarray | None = None) -> np.ndarray:
    """The pose matrix R (``geometry``'s convention) of one face's FaceMesh landmarks."""
    P = landmarks_to_viewer(np.asarray(xyz)[:N_LANDMARKS], width, height)
    return kabsch(canonical, P, weights).T


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="MediaPipe FaceMesh + canonical fit on a video")
    ap.add_argument("video", type=Path)
    ap.add_argument("--canonical", type=Path, required=True,
                    help="MediaPipe's canonical_face_model.obj (468 vertices)")
    ap.add_argument("--max-faces", type=int, default=1, help="FaceMesh's max_num_faces")
    ap.add_argument("--max-frames", type=int, default=0, help="Stop after N frames (0: all)")
    ap.add_argument("--print", type=int, default=0, metavar="N",
                    help="Print the poses of the first N frames on stderr")
    ap.add_argument("--uniform-weights", action="store_true",
                    help="Weight every landmark 1 in the fit")
    ap.add_argument("--min-detection-confidence", type=float, default=0.5)
    ap.add_argument("--min-tracking-confidence", type=float, default=0.5)
    args = ap.parse_args(argv)
    if args.max_faces < 1:
        ap.error("--max-faces must be >= 1 (FaceMesh's max_num_faces)")
    try:
        canonical = read_canonical(args.canonical)
    except (FileNotFoundError, ValueError) as e:
        print(f"peer_mediapipe_video: {e}", file=sys.stderr)
        return 3
    weights = canonical_weights(canonical, args.uniform_weights)

    import cv2
    import mediapipe as mp

    cap = cv2.VideoCapture(str(args.video))
    if not cap.isOpened():
        print(f"peer_mediapipe_video: cannot open {args.video}", file=sys.stderr)
        return 3
    frames = faces = 0
    t0 = time.perf_counter()
    with mp.solutions.face_mesh.FaceMesh(
            static_image_mode=False, max_num_faces=args.max_faces, refine_landmarks=False,
            min_detection_confidence=args.min_detection_confidence,
            min_tracking_confidence=args.min_tracking_confidence) as mesh:
        while not args.max_frames or frames < args.max_frames:
            ok, img = cap.read()
            if not ok or img is None:
                break
            h, w = img.shape[:2]
            result = mesh.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            for face in result.multi_face_landmarks or ():
                xyz = np.array([(p.x, p.y, p.z) for p in face.landmark], np.float64)
                R = pose_from_landmarks(xyz, w, h, canonical, weights)
                faces += 1
                if frames < args.print:
                    pitch, yaw, roll = matrix_to_euler_deg(R)
                    print(f"frame {frames}: yaw {yaw:+.1f} pitch {pitch:+.1f} roll {roll:+.1f}",
                          file=sys.stderr)
            frames += 1
    loop_s = time.perf_counter() - t0
    cap.release()
    if frames == 0:
        print(f"peer_mediapipe_video: no frame decodes: {args.video}", file=sys.stderr)
        return 4
    print(json.dumps({"tool": "mediapipe", "frames": frames, "faces": faces,
                      "loop_s": round(loop_s, 4), "mediapipe": mp.__version__}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
