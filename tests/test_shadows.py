"""Cast shadows and ambient occlusion (engine VERSION 9) on scenes with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from asgpose.synth import shadows
from asgpose.synth.mesh import vertex_normals
from asgpose.synth.raster import P_ATEST, P_CULL, rasterize


def _mesh(parts: list[tuple[np.ndarray, np.ndarray]], alpha: np.ndarray | None = None,
          atest: float = 0.0):
    """Packed arrays of ``(vertices, faces)`` parts: material k is part k, a white texture
    (``alpha`` on every part but the first when given), no culling."""
    verts, faces, mats = [], [], []
    base = 0
    for k, (v, f) in enumerate(parts):
        verts.append(v)
        faces.append(f + base)
        mats.append(np.full(len(f), k, np.int32))
        base += len(v)
    V = np.concatenate(verts).astype(np.float32)
    F = np.concatenate(faces).astype(np.int32)
    tex = np.full((len(parts), 8, 8, 4), 255, np.uint8)
    params = np.zeros((len(parts), 8), np.float32)
    params[:, P_CULL] = 0.0
    if alpha is not None:
        tex[1:, :, :, 3] = alpha
        params[1:, P_ATEST] = atest
    uvs = np.full((len(F), 3, 2), 0.5, np.float32)
    return V, vertex_normals(V, F), F, uvs, np.concatenate(mats), tex, params


def _grid(half: float, z: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """An (n+1)^2-vertex square in the plane z, facing -z."""
    g = np.linspace(-half, half, n + 1)
    x, y = np.meshgrid(g, g)
    v = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    f = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = i * (n + 1) + j, i * (n + 1) + j + 1, (i + 1) * (n + 1) + j + 1, \
                (i + 1) * (n + 1) + j
            f += [[a, c, b], [a, d, c]]
    return v, np.array(f)


def _sphere(r: float, centre, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere wound outward."""
    th, ph = np.meshgrid(np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n + 1))
    v = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    v = v.reshape(-1, 3) * r + np.asarray(centre, float)
    f = []
    rows = n + 1
    for i in range(2 * n):
        for j in range(n):
            a, b, c, d = i * rows + j, i * rows + j + 1, (i + 1) * rows + j + 1, (i + 1) * rows + j
            f += [[a, b, c], [a, c, d]]
    f = np.array(f)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    out = np.einsum("ij,ij->i", np.cross(e1, e2), v[f].mean(1) - centre) < 0
    f[out] = f[out][:, ::-1]
    area = np.linalg.norm(np.cross(e1, e2), axis=1)
    return v, f[area > 1e-12]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("d", [[0, 0, -1], [0.3, -0.4, -0.87], [0, 1, 0], [1, 0, 0.2]])
def test_light_frame_is_a_rotation_that_looks_away_from_the_light(d):
    L = shadows.light_frame(np.array(d, float))
    assert L @ L.T == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(L) == pytest.approx(1.0)
    assert L[2] == pytest.approx(-_unit(d))


def test_fibonacci_directions_are_unit_and_balanced():
    d = shadows.fibonacci_directions(64)
    assert np.linalg.norm(d, axis=1) == pytest.approx(np.ones(64))
    assert np.abs(d.mean(axis=0)).max() < 0.02


def test_a_square_shadows_the_floor_where_the_light_projects_it():
    """A 10 cm square 20 cm in front of a floor, lit at tan = 0.5 from the side: its shadow is
    the square moved 10 cm along x, and nothing else on the floor is dark."""
    V, N, F, uv, fm, tex, prm = _mesh([_grid(0.3, 1.0, 60), _grid(0.05, 0.8, 2)])
    floor = np.arange(61 * 61)
    d = _unit([0.5, 0.0, -1.0])  # toward the light: +x and toward the camera (-z)
    vis = shadows.visibility_from(d, V, N, F, uv, fm, tex, prm)
    x, y = V[floor, 0], V[floor, 1]
    inside = (np.abs(x + 0.1) < 0.035) & (np.abs(y) < 0.035)
    outside = (np.abs(x + 0.1) > 0.075) | (np.abs(y) > 0.075)
    assert vis[floor][inside].max() == 0.0
    assert vis[floor][outside].min() == 1.0
    # The square itself faces the light and is lit.
    assert vis[len(floor):].min() == 1.0


def test_transparent_texels_cast_no_shadow():
    V, N, F, uv, fm, tex, prm = _mesh([_grid(0.3, 1.0, 30), _grid(0.05, 0.8, 2)],
                                      alpha=np.zeros((8, 8), np.uint8), atest=0.5)
    vis = shadows.visibility_from(np.array([0.0, 0.0, -1.0]), V, N, F, uv, fm, tex, prm)
    assert vis.min() == 1.0


def test_a_sphere_shadows_its_far_side_and_not_its_lit_side():
    V, N, F, uv, fm, tex, prm = _mesh([_sphere(0.1, [0.0, 0.0, 1.0])])
    used = np.unique(F)  # the UV sphere repeats its poles; copies without faces have no normal
    for d in (_unit([0.3, -0.4, -0.87]), _unit([-1.0, 0.2, 0.1])):
        vis = shadows.visibility_from(d, V, N, F, uv, fm, tex, prm)[used]
        cos = N[used] @ d
        assert vis[cos > 0.1].min() == 1.0  # no self-shadowing ("acne") where it is lit
        assert vis[cos < -0.3].max() == 0.0  # behind itself


def test_light_visibility_shadows_only_the_key_light():
    V, N, F, uv, fm, tex, prm = _mesh([_grid(0.3, 1.0, 30), _grid(0.05, 0.8, 2)])
    dirs = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    vis = shadows.light_visibility(dirs, V, N, F, uv, fm, tex, prm)
    assert vis.shape == (len(V), 2) and vis.dtype == np.float32
    assert vis[:, 0].min() == 0.0 and vis[:, 1].min() == 1.0
    assert shadows.SHADOW_LIGHTS == 1


def test_ambient_occlusion_is_one_on_a_sphere_and_falls_in_a_well():
    V, N, F, uv, fm, tex, prm = _mesh([_sphere(0.1, [0.0, 0.0, 1.0])])
    ao = shadows.ambient_occlusion(V, N, F, uv, fm, tex, prm)
    assert ao[np.unique(F)].min() > 0.97
    # A floor with four walls 10 cm high around a 10 cm square: its centre sees the sky only
    # through the opening above, an open floor far from the walls sees its whole hemisphere.
    floor = _grid(0.3, 1.0, 30)
    h, w = 0.1, 0.05
    walls = []
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        a = np.array([[sx * w + sy * w, sy * w + sx * w], [sx * w - sy * w, sy * w - sx * w]])
        v = np.array([[a[0, 0], a[0, 1], 1.0], [a[1, 0], a[1, 1], 1.0],
                      [a[1, 0], a[1, 1], 1.0 - h], [a[0, 0], a[0, 1], 1.0 - h]])
        walls.append((v, np.array([[0, 1, 2], [0, 2, 3]])))
    V, N, F, uv, fm, tex, prm = _mesh([floor, *walls])
    # The floor's normals face -z (the open side); the walls' are not used.
    N[: len(floor[0])] = [0.0, 0.0, -1.0]
    ao = shadows.ambient_occlusion(V, N, F, uv, fm, tex, prm)
    xy = V[: len(floor[0]), :2]
    centre = np.argmin(np.linalg.norm(xy, axis=1))
    far = np.argmin(np.linalg.norm(xy - [0.28, 0.28], axis=1))
    # Cosine-weighted view of a 10 cm square opening from 10 cm below: ~0.2 of the sky.
    assert ao[centre] < 0.35
    assert ao[far] > 0.9


def test_rasterize_scales_direct_light_by_visibility_and_ambient_by_occlusion():
    """White square facing a front light 0.8 with ambient 0.2: 1.0 lit, 0.2 + 0.8 v with light
    visibility v, 0.2 a + 0.8 with ambient occlusion a."""
    v, f = _grid(0.2, 1.0, 4)
    V, N, F, uv, fm, tex, prm = _mesh([(v, f)])
    K = np.array([100.0, 100.0, 32.0, 32.0])

    def centre(vis=None, ao=None) -> np.ndarray:
        col, a, _, _ = rasterize(V, N, np.ones(len(V)), np.zeros((len(V), 4)), F, uv, fm, tex,
                                 prm, K, False, 64, 64, np.array([[0.0, 0.0, -1.0]]),
                                 np.full((1, 3), 0.8), np.full(3, 0.2),
                                 light_visibility=vis, ambient_occlusion=ao)
        return col[32, 32]

    assert centre() == pytest.approx([1.0] * 3, abs=1e-5)
    assert centre(vis=np.full((len(V), 1), 0.5)) == pytest.approx([0.6] * 3, abs=1e-5)
    assert centre(vis=np.zeros((len(V), 1))) == pytest.approx([0.2] * 3, abs=1e-5)
    assert centre(ao=np.full(len(V), 0.5)) == pytest.approx([0.9] * 3, abs=1e-5)
    # Both at 1 are the unshadowed render.
    assert centre(np.ones((len(V), 1)), np.ones(len(V))) == pytest.approx(centre(), abs=1e-6)


def test_bounds_cover_all_points_or_only_the_extent():
    P = np.random.default_rng(4).normal(size=(50, 3))
    lo_x, lo_y, hi_x, hi_y = shadows._bounds_xy(P, np.zeros(0, np.int64))
    assert (lo_x, lo_y) == tuple(P[:, :2].min(axis=0))
    assert (hi_x, hi_y) == tuple(P[:, :2].max(axis=0))
    ids = np.array([3, 7, 11], np.int64)
    got = shadows._bounds_xy(P, ids)
    assert got == (*P[ids, :2].min(axis=0), *P[ids, :2].max(axis=0))


def _floor_render(per_pixel: bool, floor_cells: int) -> np.ndarray:
    """The floor and square of the test above seen by an orthographic camera (0.6 m over
    120 px), lit by the same light (white, ambient 0.2): ``(H, W)`` brightness."""
    V, N, F, uv, fm, tex, prm = _mesh([_grid(0.3, 1.0, floor_cells), _grid(0.05, 0.8, 2)])
    d = _unit([0.5, 0.0, -1.0])
    lights, cols, amb = d[None].astype(np.float32), np.ones((1, 3), np.float32), np.full(3, 0.2)
    kw = {}
    if per_pixel:
        kw["shadow_map"] = shadows.shadow_map(d, V, F, uv, fm, tex, prm)
    else:
        kw["light_visibility"] = shadows.light_visibility(lights, V, N, F, uv, fm, tex, prm)
    color, alpha, _, _ = rasterize(V, N, np.ones(len(V), np.float32),
                                   np.zeros((len(V), 4), np.float32), F, uv, fm, tex, prm,
                                   np.array([200.0, 200.0, 59.5, 59.5]), True, 120, 120,
                                   lights, cols, amb.astype(np.float32), **kw)
    assert alpha.min() == 1.0
    return color[..., 1]


def test_per_pixel_shadows_fall_inside_triangles_per_vertex_ones_cannot():
    """A floor of two triangles: its four corners are lit, so per-vertex shadows leave it lit
    everywhere, while the per-pixel test (VERSION 11) draws the square's shadow where the light
    projects it (10 cm to the side: x from -0.15 to -0.05 m, pixels 29.5 to 49.5)."""
    lit = 0.2 + _unit([0.5, 0.0, -1.0]) @ [0.0, 0.0, -1.0]  # ambient + n.l (floor faces -z)
    dark = 0.2
    shadow = (slice(52, 68), slice(34, 46))  # rows (y), columns (x) well inside the shadow
    coarse_vertex = _floor_render(False, 1)
    assert coarse_vertex[shadow].min() == pytest.approx(lit, abs=1e-3)
    pixel = _floor_render(True, 1)
    assert pixel[shadow].max() == pytest.approx(dark, abs=1e-3)
    # Outside the shadow and the square, and off the shadow's soft 1-pixel edge: lit.
    assert pixel[:, :26].min() == pytest.approx(lit, abs=1e-3)
    assert pixel[:40, :].min() == pytest.approx(lit, abs=1e-3)
    # On a fine floor the two tests agree away from the edges.
    fine_vertex, fine_pixel = _floor_render(False, 60), _floor_render(True, 60)
    assert np.abs(fine_vertex - fine_pixel)[shadow].max() < 1e-3
