"""The numba rasterizer on scenes with known answers (no assets needed)."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose import geometry
from asgpose.synth.camera import orthographic_camera, perspective_camera
from asgpose.synth.mesh import HeadInstance, Material, procedural_head, vertex_normals
from asgpose.synth.render import Lighting, render_head

FLAT = Lighting(ambient=np.ones(3), directions=np.zeros((0, 3)), colors=np.zeros((0, 3)))


def _uv_texture(size: int = 256, alpha: np.ndarray | None = None) -> np.ndarray:
    """B = u, G = v (0..255), R = 0: colour encodes the texture coordinate."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64) + 0.5
    t = np.zeros((size, size, 4), np.uint8)
    t[..., 0] = np.round(u / size * 255)
    t[..., 1] = np.round(v / size * 255)
    t[..., 3] = 255 if alpha is None else alpha
    return t


def _quad(corners: np.ndarray, texture: np.ndarray, **material) -> HeadInstance:
    """A textured quad; corners (4, 3) in order (u, v) = (0,0), (1,0), (1,1), (0,1).

    Wound so that its front faces -z (toward the camera at Q = I).
    """
    faces = np.array([[0, 2, 1], [0, 3, 2]], np.int32)  # (b - a) x (c - a) points to -z
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    verts = np.concatenate([corners, np.zeros((1, 3))]).astype(np.float32)
    n = vertex_normals(verts, faces)
    ids = np.full(21, 0, np.int32)
    return HeadInstance(
        vertices=verts, normals=n, faces=faces, uvs=uv[faces], face_material=np.zeros(2, np.int32),
        vertex_alpha=np.ones(5, np.float32), vertex_color=np.zeros((5, 4), np.float32),
        materials=[Material(texture, specular=0.0, **material)],
        landmarks={"head_center": 4}, face_points=ids,
    )


def _square(half: float = 0.1, z: float = 0.0) -> np.ndarray:
    # x right (subject's left), y down: (u, v) = (0, 0) at top-left seen from the camera.
    return np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])


def test_square_coverage_and_culling():
    cam = perspective_camera(100, 100, fov_deg=60.0)
    inst = _quad(_square(0.1), _uv_texture())
    t = np.array([0.0, 0.0, 1.0])
    r = render_head(inst, np.eye(3), cam, FLAT, t=t)
    side = 2 * 0.1 * cam.fx / 1.0  # projected side in pixels
    assert abs(r.mask.sum() - side**2) < 4 * side  # within one pixel row per edge
    # Back side: yaw 180 degrees shows the quad's back, which is culled.
    back = render_head(inst, geometry.euler_deg_to_matrix([0.0, 180.0, 0.0]), cam, FLAT, t=t)
    assert back.mask.sum() == 0
    two_sided = _quad(_square(0.1), _uv_texture(), cull=False)
    assert render_head(two_sided, geometry.euler_deg_to_matrix([0, 180.0, 0]), cam, FLAT,
                       t=t).mask.sum() > 0.9 * side**2


def test_perspective_correct_texture():
    """A plane tilted by 60 degrees: each pixel must show the texel its ray hits."""
    cam = perspective_camera(160, 160, fov_deg=50.0)
    inst = _quad(_square(0.15), _uv_texture(512))
    R = geometry.euler_deg_to_matrix([0.0, 60.0, 0.0])
    t = np.array([0.0, 0.0, 0.6])
    r = render_head(inst, R, cam, FLAT, t=t)
    Q = r.Q
    n, p0 = Q[:, 2], t  # plane normal (the quad's z axis) and a point on it
    ex, ey = Q[:, 0], Q[:, 1]
    errs, affine_errs = [], []
    ys, xs = np.nonzero(r.alpha > 0.999)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(xs), 200, replace=False)
    # Affine (screen-space) interpolation of u over the quad, for comparison.
    P = cam.project(inst.vertices[:4] @ Q.T + t)
    for k in pick:
        x, y = xs[k], ys[k]
        d = np.array([(x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0])
        X = d * (n @ p0) / (n @ d)
        u = ((X - t) @ ex + 0.15) / 0.3
        v = ((X - t) @ ey + 0.15) / 0.3
        got = r.image[y, x, :2] / 255.0
        errs.append(np.abs(got - [u, v]).max())
        # screen-space linear guess from the projected corners (x only)
        ua = (x - P[0, 0]) / (P[1, 0] - P[0, 0])
        affine_errs.append(abs(ua - u))
    assert np.max(errs) < 0.02
    assert np.max(affine_errs) > 0.05  # the tilt is strong enough to tell the two apart


def test_alpha_test_and_blend():
    size = 64
    alpha = np.full((size, size), 255, np.uint8)
    alpha[:, : size // 2] = 0  # left half cut out
    alpha[:, size // 2: 3 * size // 4] = 77  # ~0.3: below the test, blended
    tex = _uv_texture(size, alpha)
    cam = perspective_camera(120, 120, fov_deg=60.0)
    t = np.array([0.0, 0.0, 1.0])
    hard = render_head(_quad(_square(0.2), tex, alpha_test=0.5, cull=False), np.eye(3), cam,
                       FLAT, t=t)
    soft = render_head(_quad(_square(0.2), tex, alpha_test=0.5, blend=True, cull=False),
                       np.eye(3), cam, FLAT, t=t)
    row = hard.alpha[60]
    P = cam.project(np.array([[-0.2, 0, 1.0], [0.2, 0, 1.0]]))
    x0, x1 = P[:, 0]
    xq = [int(x0 + f * (x1 - x0)) for f in (0.25, 0.625, 0.875)]
    assert row[xq[0]] == 0 and row[xq[1]] == 0 and row[xq[2]] == pytest.approx(1.0)
    srow = soft.alpha[60]
    assert srow[xq[0]] == 0
    assert srow[xq[1]] == pytest.approx(77 / 255, abs=0.02)
    assert srow[xq[2]] == pytest.approx(1.0)


def test_lambert_and_specular():
    cam = perspective_camera(64, 64, fov_deg=40.0)
    white = np.full((8, 8, 4), 255, np.uint8)
    t = np.array([0.0, 0.0, 1.0])
    light = Lighting(ambient=np.zeros(3), directions=np.array([[0.0, 0.0, -1.0]]),
                     colors=np.full((1, 3), 0.8))
    flat = render_head(_quad(_square(0.1), white), np.eye(3), cam, light, t=t)
    tilted = render_head(_quad(_square(0.1), white), geometry.euler_deg_to_matrix([0, 60, 0]),
                         cam, light, t=t)
    c = flat.image[32, 32].astype(float)
    assert c == pytest.approx([204, 204, 204], abs=2)  # 0.8 * cos(0)
    assert tilted.image[32, 32].astype(float) == pytest.approx([102, 102, 102], abs=3)  # cos 60
    shiny = _quad(_square(0.1), white)
    shiny.materials[0].specular = 0.5
    sp = render_head(shiny, np.eye(3), cam, light, t=t)
    assert sp.image[32, 32, 0] > c[0] + 50  # highlight where the half vector meets the normal


def test_orthographic_size_does_not_depend_on_distance():
    cam = orthographic_camera(80, 80, pixels_per_metre=200.0)
    inst = _quad(_square(0.1), _uv_texture(64))
    a = render_head(inst, np.eye(3), cam, FLAT, t=np.array([0.0, 0.0, 1.0])).mask.sum()
    b = render_head(inst, np.eye(3), cam, FLAT, t=np.array([0.0, 0.0, 5.0])).mask.sum()
    assert a == b
    assert abs(a - 40 * 40) <= 2 * 41


def test_supersampling_antialiases_edges():
    cam = perspective_camera(64, 64, fov_deg=60.0)
    inst = _quad(_square(0.1), _uv_texture(64))
    R = geometry.euler_deg_to_matrix([0, 0, 17.0])
    t = np.array([0.0, 0.0, 1.0])
    one = render_head(inst, R, cam, FLAT, t=t).alpha
    two = render_head(inst, R, cam, FLAT, t=t, ssaa=2).alpha
    assert set(np.unique(one)) <= {0.0, 1.0}
    frac = ((two > 0.05) & (two < 0.95)).sum()
    assert frac > 20  # edge pixels get partial coverage
    assert abs(two.sum() - one.sum()) < 0.05 * one.sum()

    def centroid(a):
        ys, xs = np.mgrid[0:a.shape[0], 0:a.shape[1]]
        return np.array([(xs * a).sum(), (ys * a).sum()]) / a.sum()

    # The supersampled camera keeps pixel centres aligned: no half-pixel shift.
    t_off = np.array([0.013, -0.021, 1.0])
    c1 = centroid(render_head(inst, R, cam, FLAT, t=t_off).alpha)
    c2 = centroid(render_head(inst, R, cam, FLAT, t=t_off, ssaa=2).alpha)
    expected = cam.project(t_off)
    assert c2 == pytest.approx(expected, abs=0.05)
    assert c1 == pytest.approx(expected, abs=0.3)


def test_same_seed_same_image():
    cam = perspective_camera(96, 96)
    R = geometry.euler_deg_to_matrix([10.0, -25.0, 5.0])
    a = render_head(procedural_head(seed=3), R, cam, size=64, ssaa=2)
    b = render_head(procedural_head(seed=3), R, cam, size=64, ssaa=2)
    c = render_head(procedural_head(seed=4), R, cam, size=64, ssaa=2)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.alpha, b.alpha)
    assert not np.array_equal(a.image, c.image)  # the seed changes the skin tone


def test_background_composite():
    cam = perspective_camera(64, 64)
    bg = np.full((64, 64, 3), (10, 200, 30), np.uint8)
    r = render_head(procedural_head(), np.eye(3), cam, background=bg)
    assert tuple(r.image[0, 0]) == (10, 200, 30)  # corner: background
    y, x = np.round(r.head_center_2d).astype(int)[::-1]
    assert r.alpha[y, x] == 1.0 and tuple(r.image[y, x]) != (10, 200, 30)
    with pytest.raises(ValueError):
        render_head(procedural_head(), np.eye(3), cam, background=bg[:10])


def test_shared_edges_are_drawn_once():
    """Pixel centres exactly on the diagonal of a quad: no crack, and no double blend."""
    cam = perspective_camera(100, 100, fov_deg=60.0)  # cx = cy = 49.5: the diagonal x = y
    t = np.array([0.0, 0.0, 1.0])
    opaque = render_head(_quad(_square(0.2), _uv_texture(32)), np.eye(3), cam, FLAT, t=t)
    tex = np.full((8, 8, 4), 255, np.uint8)
    tex[..., 3] = 128
    glass = render_head(_quad(_square(0.2), tex, alpha_test=0.9, blend=True), np.eye(3), cam,
                        FLAT, t=t)
    diag = np.arange(40, 60)
    on_edge = cam.project(np.array([[0.01, 0.01, 1.0]]))  # sanity: centre maps to 49.5 + 0.87
    assert on_edge[0, 0] == pytest.approx(on_edge[0, 1])
    assert (opaque.alpha[diag, diag] == 1.0).all()
    assert glass.alpha[diag, diag] == pytest.approx(np.full(20, 128 / 255), abs=1e-6)
    assert glass.alpha[45, 52] == pytest.approx(128 / 255, abs=1e-6)


def _occluder(z: float, alpha: np.ndarray | None = None, atest: float = 0.0, x0: float = 0.0):
    """A 0.2-wide square at depth z, centred at x0, as the packed arrays ``occluded`` wants."""
    inst = _quad(_square(0.1, z) + [x0, 0.0, 0.0], _uv_texture(8, alpha), alpha_test=atest)
    packed = inst.packed(0)
    return inst, packed


@pytest.mark.parametrize("ortho", [False, True])
def test_occluded_by_a_surface_between_point_and_camera(ortho):
    """Known answers: a point behind an opaque square is hidden, one beside it is not, and one
    just behind it (within the tolerance) is not."""
    from asgpose.synth.raster import occluded

    inst, packed = _occluder(z=1.0)
    pts = np.array([[0.0, 0.0, 1.5],  # behind the square's centre
                    [0.3, 0.0, 1.5],  # beside it
                    [0.0, 0.0, 1.01],  # 1 cm behind it: within the 2 cm tolerance
                    [0.0, 0.0, 0.8]])  # in front of it
    if not ortho:  # keep the first point on the ray through the square's centre
        pts[1] = [0.3 * 1.5, 0.0, 1.5]
    hidden = occluded(pts, np.full(4, -1), inst.vertices, inst.faces, inst.uvs,
                      inst.face_material, packed["textures"], packed["params"],
                      np.array([True]), ortho, 0.02)
    assert hidden.tolist() == [True, False, False, False]


def test_occluded_ignores_transparent_texels_non_occluding_materials_and_own_faces():
    from asgpose.synth.raster import occluded

    alpha = np.zeros((8, 8), np.uint8)
    alpha[:, :4] = 255  # opaque left half (u < 0.5), transparent right half
    inst, packed = _occluder(z=1.0, alpha=alpha, atest=0.5)
    pts = np.array([[-0.075, 0.0, 2.0], [0.075, 0.0, 2.0]])  # behind the left / right half
    args = (inst.vertices, inst.faces, inst.uvs, inst.face_material, packed["textures"],
            packed["params"])
    assert occluded(pts, np.full(2, -1), *args, np.array([True]), False, 0.02).tolist() \
        == [True, False]
    assert not occluded(pts, np.full(2, -1), *args, np.array([False]), False, 0.02).any()
    # A point 5 mm behind a corner sees the camera through its own faces unless they are
    # skipped (its own vertex: the surface it sits on does not hide it).
    corner = inst.vertices[:1].astype(np.float64) + [0.0, 0.0, 0.005]
    opaque = np.array([True])
    assert occluded(corner, np.array([-1]), *args, opaque, False, 0.0).all()
    assert not occluded(corner, np.array([0]), *args, opaque, False, 0.0).any()
