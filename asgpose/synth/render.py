"""``render_head``: one head, one pose, one camera -> image, coverage and labels.

See ``docs/SYNTH_API.md`` for the frames. The head is placed as
``X_cam = Q @ X_head + t`` with ``Q = geometry.to_camera_orientation(R)``; the label is the
apparent pose (:func:`asgpose.synth.camera.apparent_pose`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from asgpose import geometry
from asgpose.crop import LANDMARK_MARGIN, expand_box, landmark_box, landmark_crop_box
from asgpose.synth.body import articulate
from asgpose.synth.camera import Camera, apparent_pose, ray_rotation
from asgpose.synth.mesh import HeadInstance
from asgpose.synth.raster import P_SPEC, occluded, rasterize


@dataclass
class Lighting:
    """Coloured ambient plus directional lights, in the camera frame. Colours BGR."""

    ambient: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.35, 0.35]))
    #: (L, 3) unit vectors from the surface toward each light
    directions: np.ndarray = field(default_factory=lambda: np.array([[0.3, -0.4, -0.87]]))
    colors: np.ndarray = field(default_factory=lambda: np.array([[0.75, 0.75, 0.75]]))
    specular: float = 1.0  #: multiplies every material's specular strength


def default_lighting() -> Lighting:
    """One key light from the upper right of the camera plus grey ambient."""
    return Lighting()


@dataclass
class RenderResult:
    """Image and labels of one render. Pixel coordinates are those of ``image``."""

    image: np.ndarray  #: (H, W, 3) uint8 BGR
    alpha: np.ndarray  #: (H, W) float32 head coverage
    landmarks_2d: dict[str, np.ndarray]  #: name -> (2,)
    face_points_2d: np.ndarray  #: (21, 2) AFLW21-like points, NaN where not visible
    head_center_2d: np.ndarray  #: (2,)
    face_box: np.ndarray  #: (4,) tight box of the visible face points
    R: np.ndarray  #: (3, 3) label (apparent pose)
    Q: np.ndarray  #: (3, 3) rendered orientation in the camera frame
    t: np.ndarray  #: (3,) head centre in the camera frame
    camera: Camera  #: camera of ``image``
    #: (21, 2) the same points projected whether visible or not: the exact vertex projections
    #: that a landmark head learns (a hidden point still has a place under the skin or hair).
    face_points_all_2d: np.ndarray | None = None

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool coverage > 0.5."""
        return self.alpha > 0.5


def default_translation(instance: HeadInstance, camera: Camera, fill: float = 0.35) -> np.ndarray:
    """Head centre on the optical axis, far enough for the face to span ``fill`` of the width."""
    pts = instance.vertices[instance.face_points].astype(np.float64)
    width = float(np.ptp(pts[:, 0]))
    if camera.ortho:
        return np.array([0.0, 0.0, 1.0])
    return np.array([0.0, 0.0, camera.fx * width / (fill * camera.width)])


def place_head(instance: HeadInstance, R: np.ndarray, camera: Camera, t: np.ndarray | None = None,
               pose_frame: str = "camera") -> tuple[np.ndarray, np.ndarray]:
    """Orientation ``Q`` and translation ``t`` of the head in the camera frame.

    ``pose_frame="camera"``: R is the camera-frame pose. ``"apparent"``: R is the label wanted
    in the crop, so the rendered orientation is ``Q_ray @ to_camera_orientation(R)``.
    """
    t = default_translation(instance, camera) if t is None else np.asarray(t, np.float64)
    Q = geometry.to_camera_orientation(np.asarray(R, np.float64))
    if pose_frame == "apparent" and not camera.ortho:
        Q = ray_rotation(t) @ Q
    elif pose_frame not in ("camera", "apparent"):
        raise ValueError(f"pose_frame must be 'camera' or 'apparent', not {pose_frame!r}")
    return Q, t


def neck_weights(instance: HeadInstance) -> np.ndarray:
    """``(V,)`` float64 in [0, 1]: how much of the head's rotation each vertex follows.

    1 at and above the chin's height, falling smoothly (smoothstep in height) to 0 at the
    lowest vertex, the neck cut: the twist is spread over the visible neck, which stays one
    continuous surface. An instance with its own ``neck_weight`` (VERSION 6's upper body:
    0 on the torso) gives those.
    """
    if instance.neck_weight is not None:
        return instance.neck_weight
    if "neck_weights" not in instance._cache:
        y = instance.vertices[:, 1].astype(np.float64)  # head frame: y down
        y_chin = float(y[instance.landmarks["chin"]])
        y_cut = float(y.max())
        u = np.clip((y_cut - y) / max(y_cut - y_chin, 1e-6), 0.0, 1.0)
        instance._cache["neck_weights"] = u * u * (3.0 - 2.0 * u)
    return instance._cache["neck_weights"]


def posed_vertices(instance: HeadInstance, X: np.ndarray, Q: np.ndarray,
                   body: np.ndarray | None = None, *, normals: bool = False) -> np.ndarray:
    """Per-vertex head-frame vectors ``X`` ``(V, 3)`` (positions, or normals with
    ``normals=True``) rotated into the camera frame, float64; add ``t`` for positions.

    ``body``: ``None`` turns the whole mesh with ``Q`` (the neck turns with the head).
    Otherwise the orientation ``(3, 3)`` of the neck's base (VERSION 6: the torso's) in the
    camera frame: each vertex follows the rotation from ``body`` to ``Q`` by its
    :func:`neck_weights` (:func:`asgpose.synth.body.articulate`), as a real neck twists when the
    head turns on a still torso; positions turn about the instance's ``neck_pivot`` (the
    head centre when it has none; normals never move with it).
    """
    if body is None:
        return np.asarray(X, np.float64) @ Q.T
    pivot = None if normals else instance.neck_pivot
    own = X is instance.vertices or X is instance.normals
    if not own:
        return articulate(np.asarray(X, np.float64), neck_weights(instance), Q, body, pivot)
    # The engine poses a sample's vertices twice (its face points, then its render): the
    # last posing of the instance's own arrays is kept (``invalidate`` drops it).
    key = (X is instance.normals, normals, np.asarray(Q, np.float64).tobytes(),
           np.asarray(body, np.float64).tobytes())
    last = instance._cache.get("posed")
    if last is not None and last[0] == key:
        return last[1]
    out = articulate(np.asarray(X, np.float64), neck_weights(instance), Q, body, pivot)
    out.setflags(write=False)
    instance._cache["posed"] = (key, out)
    return out


def body_orientation(Q: np.ndarray, R: np.ndarray, follow: float) -> np.ndarray:
    """Orientation of the neck's base when the body took ``follow`` of the head's pose ``R``.

    ``Q`` is the head's camera-frame orientation from :func:`place_head` for ``R``;
    ``follow = 1`` is the head's own orientation, ``0`` the pose-free one (``R = I``: facing
    the camera for an apparent pose). The turn is a fraction of ``R``'s rotation angle about
    its axis.
    """
    C = geometry.to_camera_orientation(np.asarray(R, np.float64))
    rvec, _ = cv2.Rodrigues(C)
    part, _ = cv2.Rodrigues(rvec * float(follow))
    return Q @ C.T @ part


def face_points_2d(instance: HeadInstance, Q: np.ndarray, t: np.ndarray,
                   camera: Camera, body: np.ndarray | None = None) -> np.ndarray:
    """Projected AFLW21-like points, NaN where an annotator would mark them hidden. ``(21, 2)``.

    Hidden means behind skin or opaque hair (:func:`~asgpose.synth.raster.occluded`) by more
    than :data:`OCCLUSION_TOLERANCE`: the far eye behind the nose bridge, the far mouth corner
    behind the cheek, an ear under hair. No normal test: AFLW marks outline points (the nose
    tip and chin at profile, an ear lobe seen edge-on) that a normal test drops, and the box
    of the marked points frames every crop (``experiments/compare_domains.py``, "visibility").
    Needs no render, so a crop box can be framed before rendering. ``body``: as in
    :func:`posed_vertices` (a twisted neck can hide an ear lobe).
    """
    verts = posed_vertices(instance, instance.vertices, Q, body) + t
    p = camera.project(verts[instance.face_points])
    p[_occluded_points(instance, verts, camera)] = np.nan
    return p


#: VERSION 7's framing rule (VERSION 3's): a face point frames the crop when its normal makes
#: at least this cosine with the direction toward the camera (slightly negative: points on
#: the silhouette still count).
FACING_COS = -0.05
#: Head-frame direction the face looks along at R = I (toward the camera, which looks along +z).
FACE_FORWARD = np.array([0.0, 0.0, -1.0])


def facing_points_2d(instance: HeadInstance, Q: np.ndarray, t: np.ndarray,
                     camera: Camera) -> np.ndarray:
    """Projected AFLW21-like points, NaN where the surface there faces away from the camera.
    ``(21, 2)``.

    Engine VERSION 7 frames its crops with these, as VERSION 3 did: a model trained on
    VERSION 3's crops read real profiles 2° better than one trained on the occlusion test's
    (:func:`face_points_2d`; ``docs/EXPERIMENTS.md``, "Recipe v4 lengthened"), and VERSION 5's
    frame and VERSION 6's faces kept the occlusion test's framing. The eye centres have no
    surface of their own: they face :data:`FACE_FORWARD`. The ears never frame: their marked
    vertices sit inside the lobe, with normals pointing back and inward, so a normal test would
    mark the far ear at profile; VERSION 3's test dropped the ears (``tests/test_makehuman.py``).
    Face points are head vertices, which follow ``Q`` fully whatever the neck does, so no body
    orientation is needed.
    """
    from asgpose.synth.mesh import AFLW21_NAMES

    ids = instance.face_points
    X = instance.vertices[ids].astype(np.float64) @ Q.T + t
    n = instance.normals[ids].astype(np.float64)
    for name in ("right_eye_center", "left_eye_center"):
        n[AFLW21_NAMES.index(name)] = FACE_FORWARD
    n = n @ Q.T
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    # Toward the camera: -z for an orthographic one (it looks along +z), else toward its centre.
    view = np.broadcast_to([0.0, 0.0, -1.0], X.shape) if camera.ortho else -X
    view = view / np.linalg.norm(view, axis=1, keepdims=True)
    p = camera.project(X)
    p[np.sum(n * view, axis=1) < FACING_COS] = np.nan
    p[[AFLW21_NAMES.index("right_ear"), AFLW21_NAMES.index("left_ear")]] = np.nan
    return p


#: Material kinds that hide a face point behind them.
OCCLUDING_KINDS = ("skin", "hair", "cloth")
#: A surface crossed closer than this fraction of the head width to the point does not hide it
#: (the point's own neighbourhood at grazing angles).
OCCLUSION_TOLERANCE = 0.1


def _occluded_points(instance: HeadInstance, verts: np.ndarray, camera: Camera) -> np.ndarray:
    """``(21,)`` bool: which face points the head (``verts``, camera frame) hides."""
    ids = instance.face_points
    if "occlusion" not in instance._cache:
        used = np.zeros(len(instance.vertices), bool)
        used[instance.faces.ravel()] = True
        kinds = np.array([m.kind in OCCLUDING_KINDS for m in instance.materials])
        instance._cache["occlusion"] = (np.where(used[ids], ids, -1), kinds)
    skip, kinds = instance._cache["occlusion"]
    packed = instance.packed(MAX_MIP)
    head = instance.vertices[ids].astype(np.float64)
    tol = OCCLUSION_TOLERANCE * float(np.ptp(head[:, 0]))
    return occluded(verts[ids], skip, verts, instance.faces,
                    instance.uvs, instance.face_material, packed["textures"], packed["params"],
                    kinds, camera.ortho, tol)


#: Mip levels available below the full texture (512 -> 256 -> 128).
MAX_MIP = 2


def mip_level(instance: HeadInstance, t: np.ndarray, camera: Camera) -> int:
    """Texture level for the head's size in ``camera``: about one texel per pixel.

    Sampling a 512 texture for a 60-pixel face aliases (speckled skin) and thrashes the cache.
    The face is taken to span a third of the texture, as the MakeHuman head island does.
    """
    S = max(m.texture.shape[0] for m in instance.materials)
    hb = head_box(instance, t, camera)
    face_px = max(hb[2] - hb[0], 1.0)
    return int(np.clip(np.floor(np.log2(S / 3.0 / face_px)), 0, MAX_MIP))


def head_box(instance: HeadInstance, t: np.ndarray, camera: Camera) -> np.ndarray:
    """Square box of the head's projected size around the head centre (any pose). ``(4,)``."""
    pts = instance.vertices[instance.face_points].astype(np.float64)
    radius = 0.5 * float(np.ptp(pts[:, 0]))  # ear to ear / 2
    c = camera.project(t)
    r = radius * (camera.fx if camera.ortho else camera.fx / t[2])
    return np.array([c[0] - r, c[1] - r, c[0] + r, c[1] + r])


def default_crop_box(instance: HeadInstance, Q: np.ndarray, t: np.ndarray, camera: Camera,
                     pts: np.ndarray | None = None, margin: float = LANDMARK_MARGIN) -> np.ndarray:
    """The protocol crop of the visible face points, or of :func:`head_box` when they do not
    make a face box: fewer than 3 visible, one side under a fifth of the other, or the box
    under 0.4 of the head's size (views from behind the ears)."""
    pts = face_points_2d(instance, Q, t, camera) if pts is None else pts
    vis = np.isfinite(pts).all(axis=1)
    hb = head_box(instance, t, camera)
    if vis.sum() >= 3:
        x0, y0, x1, y1 = landmark_box(pts)
        w, h = x1 - x0, y1 - y0
        if min(w, h) > 0.2 * max(w, h) and max(w, h) > 0.4 * (hb[2] - hb[0]):
            return landmark_crop_box(pts, None, margin)
    return expand_box(hb, margin)


def render_head(instance: HeadInstance, R: np.ndarray, camera: Camera,
                lighting: Lighting | None = None, size: int | None = None,
                background: np.ndarray | None = None, ssaa: int = 1, *,
                t: np.ndarray | None = None, crop_box: np.ndarray | None = None,
                margin: float = LANDMARK_MARGIN, pose_frame: str = "camera",
                face_points: np.ndarray | None = None,
                body: np.ndarray | None = None, shadows: bool = False,
                shadow_pixels: bool = False) -> RenderResult:
    """Render ``instance`` with pose ``R`` seen by ``camera``.

    ``size=None`` renders the camera's full frame; ``size=S`` renders the S x S crop of
    ``crop_box`` (full-frame pixels; default: the protocol box of the visible face points with
    ``margin``), exactly what ``crop.crop(full_render, box, S)`` would show. ``background``:
    ``(H, W, 3)`` uint8 of the output size, or None for black. ``ssaa``: supersampling factor.
    ``face_points``: this view's :func:`face_points_2d` (full frame) when the caller already has
    them (the occlusion test costs a few ms). ``body``: the neck base's camera-frame
    orientation (:func:`posed_vertices`, :func:`body_orientation`); None turns the neck with the
    head. ``shadows``: the lights cast shadows and the ambient is occluded where the head hides
    the sky (:mod:`asgpose.synth.shadows`, engine VERSION 9). ``shadow_pixels``: with
    ``shadows``, the key light's shadow map is tested at every pixel rather than at the
    vertices (engine VERSION 11: edges as sharp as the map, not blurred over a triangle).
    Deterministic: no randomness inside.
    """
    lighting = default_lighting() if lighting is None else lighting
    Q, t = place_head(instance, R, camera, t, pose_frame)
    pts = face_points_2d(instance, Q, t, camera, body) if face_points is None \
        else np.array(face_points, dtype=np.float64)
    cam = camera
    if size is not None:
        if crop_box is None:
            crop_box = default_crop_box(instance, Q, t, camera, pts, margin)
        cam = camera.crop(np.asarray(crop_box, np.float64), int(size))
        # Cropping is an affine map of the pixels: move the points instead of re-projecting.
        sx, sy = cam.fx / camera.fx, cam.fy / camera.fy
        pts = np.stack([(pts[:, 0] - camera.cx) * sx + cam.cx,
                        (pts[:, 1] - camera.cy) * sy + cam.cy], axis=1)
    s = max(int(ssaa), 1)
    rcam = cam.scaled(s) if s > 1 else cam

    packed = instance.packed(mip_level(instance, t, rcam))
    if body is None:  # float32 as before: renders stay byte-identical
        Qf = Q.astype(np.float32)
        verts = instance.vertices @ Qf.T + t.astype(np.float32)
        normals = instance.normals @ Qf.T
    else:
        verts = (posed_vertices(instance, instance.vertices, Q, body) + t).astype(np.float32)
        normals = posed_vertices(instance, instance.normals, Q, body,
                                 normals=True).astype(np.float32)
    vis = ao = smap = None
    if shadows:
        vis, ao, smap = shadow_terms(instance, verts, normals, lighting, per_pixel=shadow_pixels)
    color, alpha, _, _ = rasterize(
        verts, normals, instance.vertex_alpha, instance.vertex_color, instance.faces,
        instance.uvs, instance.face_material, packed["textures"],
        _lit_params(packed["params"], lighting),
        np.array([rcam.fx, rcam.fy, rcam.cx, rcam.cy]), rcam.ortho, rcam.width, rcam.height,
        lighting.directions, lighting.colors, np.asarray(lighting.ambient, np.float32),
        light_visibility=vis, ambient_occlusion=ao, shadow_map=smap)
    if s > 1:
        color = cv2.resize(color, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    image = _composite(color, alpha, background)
    all_pts = cam.project(verts[instance.face_points].astype(np.float64))

    names = list(instance.landmarks)
    ids = [instance.landmarks[k] for k in names]
    P = cam.project(instance.vertices[ids].astype(np.float64) @ Q.T + t)
    lm = dict(zip(names, P, strict=True))
    vis = np.isfinite(pts).all(axis=1)
    # Not crop.landmark_box: its "x < 0 is missing" rule is AFLW's file format, while here a
    # negative x is a real point left of the crop or frame.
    box = np.r_[pts[vis].min(axis=0), pts[vis].max(axis=0)] if vis.any() else np.full(4, np.nan)
    return RenderResult(image=image, alpha=alpha, landmarks_2d=lm, face_points_2d=pts,
                        head_center_2d=cam.project(t), face_box=box,
                        R=apparent_pose(Q, t, cam.ortho), Q=Q, t=t, camera=cam,
                        face_points_all_2d=all_pts)


def shadow_terms(instance: HeadInstance, verts_cam: np.ndarray, normals_cam: np.ndarray,
                 lighting: Lighting, per_pixel: bool = False
                 ) -> tuple[np.ndarray | None, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Per-vertex light visibility ``(V, L)`` of ``lighting``'s lights on the posed
    ``verts_cam``, ``normals_cam`` ``(V, 3)``, the identity's ambient occlusion ``(V,)``
    (computed once in the head frame at rest and cached: it depends on the shape alone), and
    None. ``per_pixel``: instead of the visibility (None), the key light's
    :func:`~asgpose.synth.shadows.shadow_map` for the rasterizer to test per pixel (the other
    lights cast none). Shadow maps test the coarsest texture level's alpha: hair strands at
    128 texels are finer than a map pixel."""
    from asgpose.synth import shadows

    packed = instance.packed(MAX_MIP)
    mesh = (instance.faces, instance.uvs, instance.face_material, packed["textures"],
            packed["params"])
    if "ambient_occlusion" not in instance._cache:
        instance._cache["ambient_occlusion"] = shadows.ambient_occlusion(
            instance.vertices, instance.normals, *mesh)
    ao = instance._cache["ambient_occlusion"]
    dirs = np.atleast_2d(np.asarray(lighting.directions, np.float64))
    if per_pixel and len(dirs):
        return None, ao, shadows.shadow_map(dirs[0], verts_cam, *mesh)
    vis = shadows.light_visibility(lighting.directions, verts_cam, normals_cam, *mesh)
    return vis, ao, None


def _lit_params(params: np.ndarray, lighting: Lighting) -> np.ndarray:
    if lighting.specular == 1.0:
        return params
    p = params.copy()
    p[:, P_SPEC] *= lighting.specular
    return p


def _composite(color: np.ndarray, alpha: np.ndarray, background: np.ndarray | None) -> np.ndarray:
    """Premultiplied colour over the background -> uint8 BGR."""
    if background is None:
        out = color * 255.0
    else:
        bg = np.asarray(background)
        if bg.shape[:2] != alpha.shape:
            raise ValueError(f"background is {bg.shape[:2]}, the render is {alpha.shape}")
        out = color * 255.0 + (1.0 - alpha[..., None]) * bg.astype(np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
