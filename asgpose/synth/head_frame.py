"""The head frame of the labels: R = I is the pose in which MediaPipe's canonical face looks
straight at the camera (engine VERSION 5; ``docs/CONVENTIONS.md``, "The head frame").

MakeHuman's own axes (VERSION 4 and before) are the modeller's "upright": the ear axis and
the lower orbit rims roughly level. The benchmarks' labels come from model fits whose frontal
pose is a mean face looking at the camera; MediaPipe's canonical face model (Apache-2.0
geometry, ``peers/mediapipe/canonical_face_model.obj``) is such a mean face, and FaceMesh plus
its fit agrees with AFLW2000's pitch within 0.7 deg (median). So the frame is the rotation that
lays the canonical face onto the MakeHuman face: a similarity fit (scale free) started from
named point pairs (:data:`NAMED_CORRESPONDENCES`) and refined by ICP of the canonical's 468
vertices onto the MakeHuman skin (:func:`fit_canonical_face`). The named pairs alone do not pin
the frame down: fits on 5 to 8 of them range over 13 deg of pitch.

The fit is made per identity: on 40 val identities it spreads over 8 deg of pitch (std 1.9)
around a mean 1.6 deg below the base mesh's (``experiments/head_frame_fit.py``). The canonical
model is not part of the project (``DATA.md``), so the renderer cannot refit each head: it
uses the fit's first order in the identity's target weights (:func:`canonical_fit_rotation`,
the table module ``head_frame_table``, measured where the data pack is): 0.46 deg RMS of pitch
from the identities' own fits.

Frames and units: the renderer's head frame (x subject's left, y down, z back of the head,
``asgpose.synth.mesh``), metres. The canonical OBJ is in centimetres with y up and z out of the
face; :func:`read_canonical_face` converts it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.synth.head_frame_table import REFERENCE_POSE_DEG, REFERENCE_WEIGHTS, TURNS_DEG
from asgpose.synth.mh_formats import read_obj

#: Environment variable naming the canonical face OBJ (default: the data pack's copy).
CANONICAL_ENV = "ASGPOSE_CANONICAL_FACE"
#: The data pack's copy, relative to the project's parent folder.
CANONICAL_PACK_PATH = ("shared", "peers", "mediapipe", "canonical_face_model.obj")

#: MediaPipe FaceMesh vertex ids of the canonical model (0-based, as the 468 landmarks).
#: Checked on the mesh: 33/263 have x -/+ 4.45 cm (subject's right/left), 4 is the most
#: forward vertex, 2 the deepest midline point under the nose, 152 the lowest vertex.
NOSE_BASE_ID = 2

#: Named point pairs that start the fit: (name, canonical vertex id, MakeHuman point name).
#: The MakeHuman names are keys of ``MakeHumanAssets.base_landmarks["named"]``. Where a point
#: is a rule, it is the same rule on both meshes: nose tip = most forward nose point (4; after
#: the dense fit MakeHuman's lies 3 mm from MediaPipe's "nose tip" 1), subnasale = deepest
#: midline point between nose tip and upper lip, menton = low front point of the chin (152,
#: the canonical's lowest vertex; MakeHuman's ``landmarks.MENTON_TANGENT_DEG`` point).
NAMED_CORRESPONDENCES: tuple[tuple[str, int, str], ...] = (
    ("right eye, outer corner", 33, "right_eye_outer"),
    ("right eye, inner corner", 133, "right_eye_inner"),
    ("left eye, inner corner", 362, "left_eye_inner"),
    ("left eye, outer corner", 263, "left_eye_outer"),
    ("nose tip (pronasale)", 4, "nose_tip"),
    ("nose base (subnasale)", NOSE_BASE_ID, "subnasale"),
    ("right mouth corner", 61, "mouth_right"),
    ("left mouth corner", 291, "mouth_left"),
    ("chin, low front point (menton)", 152, "menton"),
    ("right brow, inner end", 107, "right_brow_inner"),
    ("right brow, top of the middle", 105, "right_brow_center"),
    ("right brow, outer end", 70, "right_brow_outer"),
    ("left brow, inner end", 336, "left_brow_inner"),
    ("left brow, top of the middle", 334, "left_brow_center"),
    ("left brow, outer end", 300, "left_brow_outer"),
)

#: Weight of the canonical points below the nose base (1 above it): MediaPipe weights its
#: Procrustes fit toward the rigid upper face; the jaw and lips move with expression.
LOWER_FACE_WEIGHT = 0.1

@dataclass(frozen=True)
class Similarity:
    """``x -> scale * R @ x + t``."""

    scale: float
    R: np.ndarray  #: (3, 3) rotation
    t: np.ndarray  #: (3,)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``(..., 3)`` -> ``(..., 3)``."""
        return self.scale * np.asarray(x, np.float64) @ self.R.T + self.t


def fit_similarity(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None,
                   with_scale: bool = True) -> Similarity:
    """Weighted least-squares similarity taking ``src`` onto ``dst`` (Umeyama 1991).

    ``src``, ``dst``: ``(N, 3)`` corresponding points; ``weights``: ``(N,)`` >= 0 (uniform
    when None). Minimises ``sum_i w_i |s R src_i + t - dst_i|^2`` over proper rotations R
    (det +1: a reflection is not a pose), scale ``s > 0`` (1 when not ``with_scale``) and t.
    """
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    cov = (b * w[:, None]).T @ a  # sum w b a^T
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    E = np.diag([1.0, 1.0, d])
    R = U @ E @ Vt
    var = float(w @ (a * a).sum(axis=1))
    s = float(np.trace(np.diag(S) @ E) / var) if with_scale else 1.0
    return Similarity(s, R, mu_d - s * R @ mu_s)


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                                c: np.ndarray) -> np.ndarray:
    """Closest point to ``p`` on triangle ``abc``, row by row: ``(N, 3)`` x4 -> ``(N, 3)``.

    Ericson, Real-Time Collision Detection, 5.1.5: the Voronoi region of ``p`` (a corner, an
    edge or the inside) decides the formula.
    """
    ab, ac = b - a, c - a
    d1, d2 = _dot(ab, p - a), _dot(ac, p - a)
    d3, d4 = _dot(ab, p - b), _dot(ac, p - b)
    d5, d6 = _dot(ab, p - c), _dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        out = a + ab * (vb / den)[:, None] + ac * (vc / den)[:, None]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        t_ac, t_ab = d2 / (d2 - d6), d1 / (d1 - d3)
        regions = (  # later entries win: corners over edges over the inside
            ((va <= 0) & (d4 >= d3) & (d5 >= d6), b + (c - b) * t_bc[:, None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[:, None]),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[:, None]),
            ((d6 >= 0) & (d5 <= d6), c),
            ((d3 >= 0) & (d4 <= d3), b),
            ((d1 <= 0) & (d2 <= 0), a),
        )
        for mask, q in regions:
            out = np.where(mask[:, None], q, out)
    return out


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", u, v)


class TriangleSurface:
    """Exact nearest points on a triangle mesh ``vertices`` ``(V, 3)``, ``faces`` ``(F, 3)``.

    Candidates: the ``k`` triangles with the nearest centroids (the mesh's triangles are of
    similar size, and the queries lie within millimetres of the surface).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> None:
        from scipy.spatial import cKDTree

        self.tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (F, 3, 3)
        n = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.k = min(int(k), len(self.tri))
        self._tree = cKDTree(self.tri.mean(axis=1))

    def nearest(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(N, 3)`` -> closest surface points ``(N, 3)`` and their triangles' unit normals
        ``(N, 3)``."""
        x = np.asarray(x, np.float64)
        _, cand = self._tree.query(x, self.k)
        cand = cand.reshape(len(x), self.k)
        t = self.tri[cand.ravel()]
        q = closest_points_on_triangles(np.repeat(x, self.k, axis=0), t[:, 0], t[:, 1], t[:, 2])
        d = np.linalg.norm(q.reshape(len(x), self.k, 3) - x[:, None], axis=2)
        best = np.argmin(d, axis=1)
        rows = np.arange(len(x))
        return q.reshape(len(x), self.k, 3)[rows, best], self.normals[cand[rows, best]]


def icp_similarity(src: np.ndarray, surface: TriangleSurface, init: Similarity,
                   weights: np.ndarray | None = None, iterations: int = 100,
                   tol: float = 1e-7) -> tuple[Similarity, float]:
    """Similarity (scale, rotation, translation) that lays points ``src`` ``(N, 3)`` onto
    ``surface``, from ``init``: minimises ``sum_i w_i d(s R src_i + t, surface)^2``.

    Gauss-Newton steps on the point-to-plane residuals at the exact nearest points, halved
    until the objective drops (a full step overshoots where a point crosses a crease of the
    mesh, and yaw then flips by 0.3 deg from step to step). Point-to-point ICP on a sampled
    surface stalls instead: from inits 5-10 deg apart it stopped up to 0.9 deg of pitch apart
    on MakeHuman's face. ``weights``: ``(N,)``, uniform when None. Stops when a step moves no
    point by ``tol`` relative to the fit's size. Returns the fit and the weighted RMS distance.
    """
    src = np.asarray(src, np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()

    def objective(fit: Similarity) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        x = fit.apply(src)
        p, n = surface.nearest(x)
        return float(w @ ((x - p) ** 2).sum(axis=1)), x, p, n

    fit = init
    obj, x, p, n = objective(fit)
    size = float(np.sqrt(w @ ((x - w @ x) ** 2).sum(axis=1)))
    for _ in range(iterations):
        m = w @ x
        xc = x - m
        # d r / d(omega, tau, sigma) of r = (x' - p) . n, x' = (1 + sigma) exp(omega) (x - m)
        # + m + tau.
        J = np.concatenate([np.cross(xc, n), n, _dot(xc, n)[:, None]], axis=1)
        step = np.linalg.solve((J * w[:, None]).T @ J, -(J * w[:, None]).T @ _dot(x - p, n))
        for _half in range(12):
            Rd = geometry.so3_exp(step[:3])
            g = 1.0 + step[6]
            trial = Similarity(g * fit.scale, Rd @ fit.R, g * Rd @ (fit.t - m) + m + step[3:6])
            t_obj, t_x, t_p, t_n = objective(trial)
            if t_obj < obj:
                break
            step = 0.5 * step
        else:
            break  # no descent along the step: converged
        moved = float(np.abs(t_x - x).max())
        fit, obj, x, p, n = trial, t_obj, t_x, t_p, t_n
        if moved < tol * size:
            break
    return fit, float(np.sqrt(obj))


def read_canonical_face(path: str | Path | None = None) -> np.ndarray:
    """The canonical face's 468 vertices in the head frame, metres. -> ``(468, 3)``.

    ``path``: the OBJ; default ``$ASGPOSE_CANONICAL_FACE``, else the data pack's copy next to
    the project. Raises FileNotFoundError when absent (the model is not shipped).
    """
    if path is None:
        env = os.environ.get(CANONICAL_ENV)
        path = Path(env) if env else Path(__file__).resolve().parents[3].joinpath(
            *CANONICAL_PACK_PATH)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"canonical face model not found: {path} (set {CANONICAL_ENV})")
    cm = read_obj(path).vertices
    if cm.shape != (468, 3):
        raise ValueError(f"{path}: {cm.shape[0]} vertices, expected MediaPipe's 468")
    # y up, z out of the face, cm -> y down, z into the head, m.
    return cm * np.array([0.01, -0.01, -0.01])


def canonical_weights(canonical: np.ndarray) -> np.ndarray:
    """``(468, 3)`` head-frame canonical points -> ``(468,)``: 1 at and above the nose base,
    :data:`LOWER_FACE_WEIGHT` below it (y down)."""
    c = np.asarray(canonical, np.float64)
    return np.where(c[:, 1] <= c[NOSE_BASE_ID, 1], 1.0, LOWER_FACE_WEIGHT)


def fit_canonical_face(canonical: np.ndarray, named_target: np.ndarray,
                       surface: TriangleSurface, weights: np.ndarray | None = None
                       ) -> tuple[Similarity, Similarity, float]:
    """Lay the canonical face onto a head: the fit that defines the label frame.

    ``canonical``: ``(468, 3)`` from :func:`read_canonical_face`; ``named_target``:
    ``(K, 3)`` the head's points of :data:`NAMED_CORRESPONDENCES`, in that order;
    ``surface``: the head's face skin, all in the head frame. ``weights``: ``(468,)``
    (default :func:`canonical_weights`).

    Returns ``(named, dense, rms)``: the similarity of the named pairs alone (the start), the
    ICP result and its weighted RMS distance (metres). ``dense.R`` takes canonical axes to the
    head's: the head's upright pose in the canonical frame is
    ``geometry.from_camera_orientation(dense.R)`` (:func:`pose_in_canonical_deg`), and
    ``dense.R.T @ x`` re-expresses head-frame points in the canonical frame.
    """
    ids = [c for _, c, _ in NAMED_CORRESPONDENCES]
    w = canonical_weights(canonical) if weights is None else weights
    named = fit_similarity(np.asarray(canonical)[ids], named_target)
    dense, rms = icp_similarity(canonical, surface, named, w)
    return named, dense, rms


def pose_in_canonical_deg(R_fit: np.ndarray) -> np.ndarray:
    """``(3, 3)`` canonical-to-head rotation of a fit -> ``(3,)`` (pitch, yaw, roll) degrees:
    the pose, in the canonical frame, of the head shown in its own upright axes."""
    return geometry.matrix_to_euler_deg(geometry.from_camera_orientation(R_fit))


def face_surface(vertices: np.ndarray, skin_faces: np.ndarray, menton: int) -> TriangleSurface:
    """The part of a head's skin the canonical face can lie on: in front of the ear axis
    (z < 0) and above 1 cm below the chin (no neck). ``(V, 3)`` head frame, ``(F, 3)``.

    The fit hardly depends on the cut: all skin, z < 0 and z < -2 cm agree within 0.05 deg.
    """
    v = np.asarray(vertices, np.float64)
    c = v[skin_faces].mean(axis=1)
    keep = (c[:, 2] < 0.0) & (c[:, 1] < v[menton, 1] + 0.01)
    return TriangleSurface(v, np.asarray(skin_faces)[keep])


def turn_of(weights: Mapping[str, float]) -> np.ndarray:
    """Rotation vector ``(3,)`` (radians, head frame) by which target ``weights`` turn the
    canonical fit away from the reference head's (:data:`head_frame_table.TURNS_DEG`)."""
    om = np.zeros(3)
    # Sorted: a set's order changes with the process's hash seed, and a different summation
    # order would change the last bits of the vertices from one worker to another.
    for k in sorted(set(weights) | set(REFERENCE_WEIGHTS)):
        turn = TURNS_DEG.get(k)
        if turn is not None:
            om += (weights.get(k, 0.0) - REFERENCE_WEIGHTS.get(k, 0.0)) * np.asarray(turn)
    return np.deg2rad(om)


def canonical_fit_rotation(weights: Mapping[str, float] | None = None) -> np.ndarray:
    """``(3, 3)`` rotation of the canonical fit (canonical axes -> MakeHuman's head axes) of
    the identity with shape and macro target ``weights`` (expression targets are ignored:
    the frame follows the face's build, as a labeller's model separates expression from pose).

    First order about the reference head (MakeHuman's default human,
    :data:`REFERENCE_POSE_DEG`): ``exp(sum_k (w_k - w_ref,k) turn_k) @ R_ref``, with each
    target's turn measured by refitting the reference head with that target
    (``experiments/head_frame_fit.py``). Against the own dense fits of 40 val identities:
    0.46 deg RMS of pitch (1.47 at most), 0.10 of yaw, 0.28 of roll; one fit for all (the base
    mesh's) would be 2.47 deg RMS of pitch off.
    """
    R_ref = geometry.to_camera_orientation(geometry.euler_deg_to_matrix(REFERENCE_POSE_DEG))
    return geometry.so3_exp(turn_of(weights or {})) @ R_ref


def canonical_from_makehuman(weights: Mapping[str, float] | None = None) -> np.ndarray:
    """``(3, 3)`` M: a point of the identity's head in MakeHuman's axes, ``x``, is ``M @ x`` in
    the canonical frame (the transpose of :func:`canonical_fit_rotation`)."""
    return canonical_fit_rotation(weights).T
