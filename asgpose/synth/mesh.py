"""Mesh containers of the synthetic renderer and a procedural test head.

Head frame (every head's model space): origin = head centre (the rotation centre), x = the
subject's left, y = down, z = back of the head (OpenCV-like). At ``Q = I`` the face looks at
the camera: the nose tip has the most negative z. Units: metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from asgpose.face_points import AFLW21_FLIP, AFLW21_NAMES  # noqa: F401 - re-exported for synth

#: Named landmarks every head labels (right/left are the subject's).
LANDMARK_NAMES = (
    "head_center", "nose_tip", "right_eye_outer", "right_eye_inner", "left_eye_inner",
    "left_eye_outer", "mouth_right", "mouth_left", "chin",
)



@dataclass
class Material:
    """Surface of a part: texture plus shading and transparency flags."""

    texture: np.ndarray  #: (S, S, 4) uint8 BGRA; A = 255 where opaque
    specular: float = 0.15
    shininess: float = 20.0
    alpha_test: float = 0.0  #: 0 = opaque; else fragments with alpha below it are discarded
    blend: bool = False  #: blend the fractional alpha below the test over what lies behind
    cull: bool = True  #: back-face culling
    back_color: tuple[float, float, float] | None = None  #: BGR for back faces when not culled
    kind: str = "skin"  #: "skin" | "eye" | "brow" | "hair" | "lash" | "cloth" | "other"


@dataclass
class HeadInstance:
    """One identity with everything precomputed, reused for many renders.

    Landmarks are vertex ids; points that are not on the surface (the head centre) are extra
    vertices that no face uses.
    """

    vertices: np.ndarray  #: (V, 3) float32, head frame, metres
    normals: np.ndarray  #: (V, 3) float32 unit vertex normals
    faces: np.ndarray  #: (F, 3) int32
    uvs: np.ndarray  #: (F, 3, 2) float32 per-corner texture coordinates (u right, v down)
    face_material: np.ndarray  #: (F,) int32 index into ``materials``
    vertex_alpha: np.ndarray  #: (V,) float32 (neck fade; 1 elsewhere)
    vertex_color: np.ndarray  #: (V, 4) float32 BGR + weight mixed into the albedo (collar)
    materials: list[Material]
    landmarks: dict[str, int]  #: LANDMARK_NAMES -> vertex id
    face_points: np.ndarray  #: (21,) int32 vertex ids in AFLW21_NAMES order
    name: str = ""
    meta: dict = field(default_factory=dict)
    #: (V,) float64 share of the head's turn each vertex follows (VERSION 6's upper body:
    #: 1 on the head, 0 on the torso; ``synth.body``). None: the renderer's height rule.
    neck_weight: np.ndarray | None = None
    #: (3,) float64 head-frame pivot of the neck's turn (VERSION 6); None: the head centre.
    neck_pivot: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def landmarks_head(self) -> dict[str, np.ndarray]:
        """Name -> ``(3,)`` head-frame position."""
        return {k: self.vertices[i].astype(np.float64) for k, i in self.landmarks.items()}

    def packed(self, level: int = 0) -> dict:
        """Arrays the rasterizer wants, built once and cached: the texture stack
        ``(T, S, S, 4)`` (mip ``level``: S halved ``level`` times) and the params table."""
        key = f"packed{level}"
        cache = self._cache.get(key)
        if cache is not None:
            return cache
        import cv2

        # Materials often share one texture (the skin's, up to seven times in VERSION 6):
        # each distinct texture is resized once per level and copied into the stack.
        first: dict[int, int] = {}
        for k, m in enumerate(self.materials):
            first.setdefault(id(m.texture), k)
        if level > 0:
            base = self.packed(level - 1)
            S = max(base["textures"].shape[1] // 2, 1)
            tex = np.empty((len(self.materials), S, S, 4), np.uint8)
            for k, m in enumerate(self.materials):
                j = first[id(m.texture)]
                if j < k:
                    tex[k] = tex[j]
                elif m.texture.shape[:2] == (S, S):
                    # A map smaller than the stack's (VERSION 6's painted skin) is its own
                    # level here, not the halving of its upsampled copy.
                    tex[k] = m.texture
                else:
                    tex[k] = cv2.resize(base["textures"][k], (S, S),
                                        interpolation=cv2.INTER_AREA)
            out = {"textures": tex, "params": base["params"]}
            self._cache[key] = out
            return out
        size = max(m.texture.shape[0] for m in self.materials)
        tex = np.zeros((len(self.materials), size, size, 4), np.uint8)
        params = np.zeros((len(self.materials), 8), np.float32)
        for k, m in enumerate(self.materials):
            j = first[id(m.texture)]
            t = m.texture
            if j < k:
                tex[k] = tex[j]
            elif t.shape[0] != size or t.shape[1] != size:
                # INTER_AREA shrinks; enlarging it is nearest-neighbour (blocky texels).
                up = t.shape[0] < size
                tex[k] = cv2.resize(t, (size, size), interpolation=cv2.INTER_LINEAR if up
                                    else cv2.INTER_AREA)
            else:
                tex[k] = t
            back = m.back_color if m.back_color is not None else (-1.0, -1.0, -1.0)
            params[k] = (m.specular, m.shininess, m.alpha_test, float(m.blend), float(m.cull),
                         back[0], back[1], back[2])
        out = {"textures": tex, "params": params}
        self._cache[key] = out
        return out

    def invalidate(self) -> None:
        """Drop cached arrays after editing ``materials`` or textures in place."""
        self._cache.clear()


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals. ``(V, 3)``, ``(F, 3)`` -> ``(V, 3)`` float32 unit vectors.

    Winding: faces are counter-clockwise seen from outside in a right-handed frame, so
    ``(b - a) x (c - a)`` points outward. Unused vertices get (0, 0, -1).
    """
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    n = np.zeros_like(v)
    for k in range(3):  # bincount: an order of magnitude faster than np.add.at
        for c in range(3):
            n[:, c] += np.bincount(faces[:, k], weights=fn[:, c], minlength=len(v))
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 1e-20, n / np.maximum(ln, 1e-20), np.array([0.0, 0.0, -1.0]))
    return n.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Procedural head (tests and demos without assets)

_HALF = np.array([0.075, 0.105, 0.095])  # ellipsoid semi-axes: x (width), y (height), z (depth)


def _bump(p: np.ndarray, centre: np.ndarray, sigma: float) -> np.ndarray:
    d2 = ((p - centre) ** 2).sum(-1)
    return np.exp(-d2 / (2 * sigma**2))


def _procedural_surface(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Surface points of the procedural head for lat in [-pi/2, pi/2] (up..down), lon (0 = face)."""
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), -np.cos(lat) * np.cos(lon)], -1)
    p = d * _HALF
    # Features as radial offsets, defined on the unit-sphere direction so they move with it.
    nose = 0.028 * _bump(d, np.array([0.0, 0.12, -0.99]), 0.10)
    nose += 0.010 * _bump(d, np.array([0.0, -0.05, -1.0]), 0.14)  # bridge
    sockets = -0.010 * (_bump(d, np.array([0.36, -0.22, -0.90]), 0.12)
                        + _bump(d, np.array([-0.36, -0.22, -0.90]), 0.12))
    chin = 0.010 * _bump(d, np.array([0.0, 0.75, -0.65]), 0.18)
    r = 1.0 + (nose + sockets + chin) / np.linalg.norm(p, axis=-1)
    return p * r[..., None]


# Landmark directions on the unit sphere (before features), x = subject's left.
_PROC_DIRS = {
    "nose_tip": (0.0, 0.12, -0.99),
    "right_eye_outer": (-0.55, -0.22, -0.80), "right_eye_inner": (-0.17, -0.22, -0.96),
    "left_eye_inner": (0.17, -0.22, -0.96), "left_eye_outer": (0.55, -0.22, -0.80),
    "right_eye_center": (-0.36, -0.22, -0.90), "left_eye_center": (0.36, -0.22, -0.90),
    "mouth_right": (-0.26, 0.42, -0.87), "mouth_left": (0.26, 0.42, -0.87),
    "mouth_center": (0.0, 0.42, -0.91), "chin": (0.0, 0.75, -0.65),
    "right_brow_outer": (-0.60, -0.42, -0.68), "right_brow_center": (-0.38, -0.45, -0.80),
    "right_brow_inner": (-0.14, -0.42, -0.90),
    "left_brow_inner": (0.14, -0.42, -0.90), "left_brow_center": (0.38, -0.45, -0.80),
    "left_brow_outer": (0.60, -0.42, -0.68),
    "right_ear": (-1.0, 0.15, 0.0), "left_ear": (1.0, 0.15, 0.0),
    "nose_right": (-0.12, 0.22, -0.97), "nose_left": (0.12, 0.22, -0.97),
}


def _dir_to_latlon(d: tuple[float, float, float]) -> tuple[float, float]:
    x, y, z = np.asarray(d, dtype=np.float64) / np.linalg.norm(d)
    return float(np.arcsin(y)), float(np.arctan2(x, -z))


def _procedural_texture(size: int, rng: np.random.Generator) -> np.ndarray:
    """BGRA texture in the (lon, lat) UV layout of :func:`procedural_head`."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64) + 0.5
    lon = (u / size - 0.5) * 2 * np.pi
    lat = (v / size - 0.5) * np.pi
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), -np.cos(lat) * np.cos(lon)], -1)
    skin = np.array([0.55, 0.65, 0.85]) * (0.9 + 0.2 * rng.random())
    img = np.broadcast_to(skin, d.shape).copy()
    # Low-contrast checker: makes texture warping visible in tests.
    img *= (0.95 + 0.05 * (((u // 16) + (v // 16)) % 2))[..., None]

    def paint(key, sigma, color, strength=1.0):
        w = strength * _bump(d, np.asarray(_PROC_DIRS[key]) / np.linalg.norm(_PROC_DIRS[key]),
                             sigma)[..., None]
        nonlocal img
        img = img * (1 - w) + np.asarray(color) * w

    for side in ("left", "right"):
        paint(f"{side}_eye_center", 0.07, (0.95, 0.95, 0.95))
        paint(f"{side}_eye_center", 0.03, (0.25, 0.2, 0.15))
        paint(f"{side}_brow_center", 0.05, (0.15, 0.2, 0.25), 0.8)
    paint("mouth_center", 0.07, (0.3, 0.3, 0.7), 0.7)
    hair = np.clip((-d[..., 1] - 0.55) * 6 + np.clip(d[..., 2] - 0.2, 0, 1) * 3, 0, 1)[..., None]
    img = img * (1 - hair) + np.array([0.1, 0.15, 0.2]) * hair
    out = np.empty((size, size, 4), np.uint8)
    out[..., :3] = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    out[..., 3] = 255
    return out


def procedural_head(seed: int = 0, n_lat: int = 48, n_lon: int = 64,
                    texture_size: int = 256) -> HeadInstance:
    """A textured ellipsoid head with nose, eye sockets and chin: the renderer's test subject.

    Landmarks are the vertices nearest to fixed directions on the surface; the head centre is an
    extra vertex at the origin. The UV seam is at the back of the head.
    """
    rng = np.random.default_rng(seed)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    lon = np.linspace(-np.pi, np.pi, n_lon + 1)
    LA, LO = np.meshgrid(lat, lon, indexing="ij")
    grid = _procedural_surface(LA, LO)  # (n_lat+1, n_lon+1, 3), with a duplicated seam column
    verts = grid.reshape(-1, 3)
    uv_grid = np.stack([(LO / (2 * np.pi) + 0.5), (LA / np.pi + 0.5)], -1).reshape(-1, 2)

    def vid(i, j):
        return i * (n_lon + 1) + j

    faces = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = vid(i, j), vid(i, j + 1), vid(i + 1, j + 1), vid(i + 1, j)
            # Outward winding: lat grows downward (+y), lon grows toward +x on the face.
            faces.append((a, d, c))
            faces.append((a, c, b))
    faces = np.asarray(faces, dtype=np.int64)
    # Remove degenerate triangles at the poles.
    p = verts[faces]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    faces = faces[area > 1e-12]
    uvs = uv_grid[faces].astype(np.float32)
    normals = vertex_normals(verts, faces)
    if np.mean(np.sum(normals * verts, axis=1)) < 0:  # make sure faces wind outward
        faces = faces[:, ::-1].copy()
        uvs = uvs[:, ::-1].copy()
        normals = vertex_normals(verts, faces)

    landmarks: dict[str, int] = {}
    ids: dict[str, int] = {}
    for key, d in _PROC_DIRS.items():
        la, lo = _dir_to_latlon(d)
        target = _procedural_surface(np.array(la), np.array(lo))
        ids[key] = int(np.argmin(((verts - target) ** 2).sum(1)))
    verts = np.concatenate([verts, np.zeros((1, 3))])  # head centre: the origin
    normals = np.concatenate([normals, np.array([[0.0, 0.0, -1.0]], np.float32)])
    ids["head_center"] = len(verts) - 1
    for k in LANDMARK_NAMES:
        landmarks[k] = ids[k]
    tex = _procedural_texture(texture_size, rng)
    mat = Material(texture=tex, specular=0.2, shininess=16.0, kind="skin")
    return HeadInstance(
        vertices=verts.astype(np.float32), normals=normals, faces=faces.astype(np.int32),
        uvs=uvs, face_material=np.zeros(len(faces), np.int32),
        vertex_alpha=np.ones(len(verts), np.float32),
        vertex_color=np.zeros((len(verts), 4), np.float32), materials=[mat], landmarks=landmarks,
        face_points=np.array([ids[k] for k in AFLW21_NAMES], np.int32),
        name=f"procedural:{seed}", meta={"seed": seed},
    )
