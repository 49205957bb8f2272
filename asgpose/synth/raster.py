"""CPU z-buffer rasterizer (numba): no GL, no display.

Three passes over one packed triangle list (see :func:`rasterize`):

1. visibility: z-buffer of opaque and alpha-tested triangles, storing per pixel the face id
   and perspective-correct barycentrics (deferred shading: overdraw costs a depth compare);
2. shading of the visible pixel: bilinear texture, per-pixel Lambert + Blinn-Phong with coloured
   ambient and directional lights;
3. blending of the fractional alpha left below the alpha test (hair, brow edges) over pass 2,
   without depth writes.

:func:`depth_map` runs pass 1 alone from a light (shadow maps, :mod:`asgpose.synth.shadows`).

Passes 1 and 3 walk the faces alike (setup, culling, coverage, the depth test) and are one
function, :func:`_scan_pass`, with the pass as a flag: they cannot drift apart on which pixels
a face covers.

:func:`occluded` ray-tests surface points against the same packed arrays (which face points an
annotator would mark), without rendering.

Depth key per pixel: ``1/z`` for perspective (linear in screen space), ``-z`` for orthographic;
larger is nearer. Pixel centres are at integer coordinates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Material parameter columns (``mat_params``).
P_SPEC, P_SHINE, P_ATEST, P_BLEND, P_CULL, P_BACK_B, P_BACK_G, P_BACK_R = range(8)
#: Fractional alpha below which a blended fragment is ignored.
BLEND_MIN = 0.04
_NEAR = 1e-3
#: Barycentric band around an edge where the stepped values are re-decided exactly.
_TOL = 1e-7


@njit(cache=True, inline="always")
def _sample(tex, m, u, v, out):
    """Bilinear BGRA lookup of texture ``m`` at normalised (u right, v down); clamps at edges."""
    S = tex.shape[1]
    x = u * S - 0.5
    y = v * S - 0.5
    if x < 0.0:
        x = 0.0
    if y < 0.0:
        y = 0.0
    if x > S - 1.0:
        x = S - 1.0
    if y > S - 1.0:
        y = S - 1.0
    x0 = int(x)
    y0 = int(y)
    x1 = x0 + 1 if x0 + 1 < S else x0
    y1 = y0 + 1 if y0 + 1 < S else y0
    fx = x - x0
    fy = y - y0
    for c in range(4):
        a = tex[m, y0, x0, c] * (1.0 - fx) + tex[m, y0, x1, c] * fx
        b = tex[m, y1, x0, c] * (1.0 - fx) + tex[m, y1, x1, c] * fx
        out[c] = (a * (1.0 - fy) + b * fy) * (1.0 / 255.0)


@njit(cache=True, inline="always")
def _alpha_at(tex, m, u, v):
    """Nearest-texel alpha, cheap enough for the visibility pass."""
    S = tex.shape[1]
    x = int(u * S)
    y = int(v * S)
    x = min(max(x, 0), S - 1)
    y = min(max(y, 0), S - 1)
    return tex[m, y, x, 3] * (1.0 / 255.0)


@njit(cache=True, inline="always")
def _shade(tex, params, m, back, u, v, nx, ny, nz, px, py, pz, ortho, ldir, lcol, amb, mix,
           rgba, lvis, use_vis, aof):
    """Shaded BGR (in rgba[:3]) and texture alpha (rgba[3]) of one fragment.

    ``mix`` (4,): BGR and weight of a colour blended into the albedo (neck collar, tints).
    ``lvis`` (L,): how much of each light reaches the fragment (cast shadows), used when
    ``use_vis``; ``aof``: the ambient's share that reaches it (ambient occlusion), used when
    below 1. Both off multiply nothing, so renders without them keep their bytes.
    """
    _sample(tex, m, u, v, rgba)
    if mix[3] > 0.0:
        for c in range(3):
            rgba[c] = (1.0 - mix[3]) * rgba[c] + mix[3] * mix[c]
    if back and params[m, P_BACK_B] >= 0.0:
        # Inside of a surface (mouth cavity, neck opening): dark flat colour.
        for c in range(3):
            rgba[c] = params[m, P_BACK_B + c] * (amb[c] + 0.3)
        return
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if ln > 0.0:
        nx /= ln
        ny /= ln
        nz /= ln
    if ortho:
        vx, vy, vz = 0.0, 0.0, -1.0
    else:
        lp = np.sqrt(px * px + py * py + pz * pz)
        vx, vy, vz = -px / lp, -py / lp, -pz / lp
    if nx * vx + ny * vy + nz * vz < 0.0:  # two-sided lighting (hair cards, back faces)
        nx, ny, nz = -nx, -ny, -nz
    dr = amb[0]
    dg = amb[1]
    db = amb[2]
    if aof < 1.0:
        dr *= aof
        dg *= aof
        db *= aof
    sr = 0.0
    sg = 0.0
    sb = 0.0
    spec = params[m, P_SPEC]
    shine = params[m, P_SHINE]
    for k in range(ldir.shape[0]):
        lx, ly, lz = ldir[k, 0], ldir[k, 1], ldir[k, 2]
        nl = nx * lx + ny * ly + nz * lz
        if nl <= 0.0:
            continue
        sv = 1.0
        if use_vis:
            sv = lvis[k]
            if sv <= 0.0:
                continue
            nl *= sv
        dr += nl * lcol[k, 0]
        dg += nl * lcol[k, 1]
        db += nl * lcol[k, 2]
        if spec > 0.0:
            hx, hy, hz = lx + vx, ly + vy, lz + vz
            hl = np.sqrt(hx * hx + hy * hy + hz * hz)
            if hl > 0.0:
                nh = (nx * hx + ny * hy + nz * hz) / hl
                if nh > 0.5:  # below, nh**shine is negligible for any shininess used
                    s = spec * nh**shine
                    if use_vis:
                        s *= sv
                    sr += s * lcol[k, 0]
                    sg += s * lcol[k, 1]
                    sb += s * lcol[k, 2]
    rgba[0] = rgba[0] * dr + sr
    rgba[1] = rgba[1] * dg + sg
    rgba[2] = rgba[2] * db + sb


@njit(cache=True)
def _project(verts, fx, fy, cx, cy, ortho):
    V = verts.shape[0]
    scr = np.empty((V, 4), np.float64)  # x, y, depth key, perspective weight q = 1/z
    for i in range(V):
        X = verts[i, 0]
        Y = verts[i, 1]
        Z = verts[i, 2]
        if ortho:
            scr[i, 0] = fx * X + cx
            scr[i, 1] = fy * Y + cy
            scr[i, 2] = -Z
            scr[i, 3] = 1.0
        else:
            zz = Z if Z > _NEAR else _NEAR
            scr[i, 0] = fx * X / zz + cx
            scr[i, 1] = fy * Y / zz + cy
            scr[i, 2] = 1.0 / zz
            scr[i, 3] = 1.0 / zz if Z > _NEAR else -1.0
    return scr


@njit(cache=True, inline="always")
def _setup(scr, faces, f, W, H):
    """Screen setup of face f -> (ok, area, xmin, xmax, ymin, ymax).

    Branchy min/max on purpose: numba's builtin ``min`` of floats was 5x slower here.
    """
    i0 = faces[f, 0]
    i1 = faces[f, 1]
    i2 = faces[f, 2]
    if scr[i0, 3] < 0.0 or scr[i1, 3] < 0.0 or scr[i2, 3] < 0.0:  # behind the near plane
        return False, 0.0, 0, 0, 0, 0
    x0 = scr[i0, 0]
    y0 = scr[i0, 1]
    x1 = scr[i1, 0]
    y1 = scr[i1, 1]
    x2 = scr[i2, 0]
    y2 = scr[i2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    lo = x0
    if x1 < lo:
        lo = x1
    if x2 < lo:
        lo = x2
    hi = x0
    if x1 > hi:
        hi = x1
    if x2 > hi:
        hi = x2
    ylo = y0
    if y1 < ylo:
        ylo = y1
    if y2 < ylo:
        ylo = y2
    yhi = y0
    if y1 > yhi:
        yhi = y1
    if y2 > yhi:
        yhi = y2
    if hi < 0.0 or yhi < 0.0 or lo > W - 1.0 or ylo > H - 1.0:
        return False, 0.0, 0, 0, 0, 0
    xmin = int(np.ceil(lo))
    xmax = int(np.floor(hi))
    ymin = int(np.ceil(ylo))
    ymax = int(np.floor(yhi))
    if xmin < 0:
        xmin = 0
    if ymin < 0:
        ymin = 0
    if xmax > W - 1:
        xmax = W - 1
    if ymax > H - 1:
        ymax = H - 1
    ok = area != 0.0 and xmin <= xmax and ymin <= ymax
    return ok, area, xmin, xmax, ymin, ymax


@njit(cache=True, inline="always")
def _top_left(a, b):
    """Fill rule for pixel centres exactly on an edge with inward normal (a, b): a shared edge
    belongs to exactly one of its two triangles (no crack, no double blend). The edge
    functions are evaluated directly, so the two triangles see exactly opposite values."""
    return a > 0.0 or (a == 0.0 and b > 0.0)


@njit(cache=True, inline="always")
def _edges(scr, i0, i1, i2, area):
    """Coverage constants of a set-up triangle.

    -> (vertex xy ``(x0, y0, x1, y1, x2, y2)``, orientation sign ``sg``, ``sg / area``, the
    fill-rule flags of the three edges, the barycentric planes ``(A0, B0, C0, A1, B1, C1)``
    with ``b_k = A_k px + B_k py + C_k``).
    """
    x0, y0 = scr[i0, 0], scr[i0, 1]
    x1, y1 = scr[i1, 0], scr[i1, 1]
    x2, y2 = scr[i2, 0], scr[i2, 1]
    sg = 1.0 if area > 0.0 else -1.0
    tl = (_top_left(sg * (y1 - y2), sg * (x2 - x1)), _top_left(sg * (y2 - y0), sg * (x0 - x2)),
          _top_left(sg * (y0 - y1), sg * (x1 - x0)))
    planes = ((y1 - y2) / area, (x2 - x1) / area, (x1 * y2 - x2 * y1) / area,
              (y2 - y0) / area, (x0 - x2) / area, (x2 * y0 - x0 * y2) / area)
    return (x0, y0, x1, y1, x2, y2), sg, sg / area, tl, planes


@njit(cache=True, inline="always")
def _cover(b0, b1, px, py, xy, sg, inv, tl):
    """Is pixel centre (px, py) outside the triangle? -> (out, b0, b1, b2).

    ``b0``, ``b1``: the barycentrics stepped along the row. Within rounding of an edge they are
    re-decided with the exact edge functions and returned exact, so the caller steps on from
    the exact values.
    """
    b2 = 1.0 - b0 - b1
    out = b0 < -_TOL or b1 < -_TOL or b2 < -_TOL
    if not out and (b0 < _TOL or b1 < _TOL or b2 < _TOL):
        x0, y0, x1, y1, x2, y2 = xy
        e0 = sg * ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py))
        e1 = sg * ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py))
        e2 = sg * ((x0 - px) * (y1 - py) - (x1 - px) * (y0 - py))
        out = (e0 < 0.0 or e1 < 0.0 or e2 < 0.0 or (e0 == 0.0 and not tl[0])
               or (e1 == 0.0 and not tl[1]) or (e2 == 0.0 and not tl[2]))
        b0 = e0 * inv
        b1 = e1 * inv
        b2 = 1.0 - b0 - b1
    return out, b0, b1, b2


@njit(cache=True, inline="always")
def _face_uv(uvs, f, w0, w1, w2):
    """Texture coordinates (u, v) at barycentrics w of face f (uvs are per face corner)."""
    u = w0 * uvs[f, 0, 0] + w1 * uvs[f, 1, 0] + w2 * uvs[f, 2, 0]
    v = w0 * uvs[f, 0, 1] + w1 * uvs[f, 1, 1] + w2 * uvs[f, 2, 1]
    return u, v


@njit(cache=True, inline="always")
def _lerp3(a, i0, i1, i2, w0, w1, w2):
    """The 3-vector rows i0, i1, i2 of ``a`` blended by barycentrics w -> (x, y, z)."""
    x = w0 * a[i0, 0] + w1 * a[i1, 0] + w2 * a[i2, 0]
    y = w0 * a[i0, 1] + w1 * a[i1, 1] + w2 * a[i2, 1]
    z = w0 * a[i0, 2] + w1 * a[i1, 2] + w2 * a[i2, 2]
    return x, y, z


@njit(cache=True, inline="always")
def _fragment_light(vvis, vao, i0, i1, i2, w0, w1, w2, lvis):
    """Per-vertex light visibility ``vvis`` ``(V, L)`` blended into ``lvis`` ``(L,)`` at
    barycentrics w, and the blended ambient occlusion (1 when ``vao`` is empty)."""
    if vvis.shape[0] > 0:
        for k in range(lvis.shape[0]):
            lvis[k] = w0 * vvis[i0, k] + w1 * vvis[i1, k] + w2 * vvis[i2, k]
    if vao.shape[0] > 0:
        return w0 * vao[i0] + w1 * vao[i1] + w2 * vao[i2]
    return 1.0


@njit(cache=True, inline="always")
def _pixel_light(smap, sp, X, Y, Z, nx, ny, nz):
    """Share of the key light that reaches the camera-frame point ``(X, Y, Z)`` with normal
    ``n``: :func:`asgpose.synth.shadows.visibility_from`'s percentage-closer test, per pixel.

    ``smap`` ``(Hs, Ws)``: the light's depth map (key ``-z``, larger nearer); ``sp`` ``(16,)``:
    the light frame's rows ``L`` (9), the map's ``scale, cx, cy``, the bias in map pixels and
    per unit of slope, the slope cap, and the window's half-width
    (:func:`asgpose.synth.shadows.shadow_map`).
    """
    lx = sp[0] * X + sp[1] * Y + sp[2] * Z
    ly = sp[3] * X + sp[4] * Y + sp[5] * Z
    lz = sp[6] * X + sp[7] * Y + sp[8] * Z
    scale = sp[9]
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    c = abs(nx * sp[6] + ny * sp[7] + nz * sp[8]) / ln if ln > 0.0 else 1.0
    slope = min(np.sqrt(max(1.0 - c * c, 0.0)) / max(c, 1e-6), sp[14])
    limit = -lz + (sp[12] + sp[13] * slope) / scale
    return closer_share(smap, lx * scale + sp[10], ly * scale + sp[11], limit, int(sp[15]))


@njit(cache=True, inline="always")
def closer_share(depth, x, y, limit, r):
    """The percentage-closer test: the share of the ``(2r+1)^2`` pixels of the depth map
    ``depth`` ``(H, W)`` (key ``-z``, larger nearer) around the map point ``(x, y)`` (rounded to
    the nearest pixel) whose depth is not above ``limit``; pixels off the map count as lit."""
    H, W = depth.shape
    cx = int(np.floor(x + 0.5))
    cy = int(np.floor(y + 0.5))
    lit = 0
    for dy in range(-r, r + 1):
        yy = cy + dy
        for dx in range(-r, r + 1):
            xx = cx + dx
            if xx < 0 or yy < 0 or xx >= W or yy >= H or depth[yy, xx] <= limit:
                lit += 1
    return lit / ((2 * r + 1) * (2 * r + 1))


@njit(cache=True, inline="always")
def _scan_pass(blend, scr, verts, normals, valpha, vcol, faces, uvs, fmat, tex, params, ortho,
               ldir, lcol, amb, depth, fid, bary, color, alpha, rgba, mix, vvis, vao, lvis,
               smap, sp):
    """Pass 1 (``blend`` False) or pass 3 (True): each face of the pass set up, culled, its
    covered pixels walked span by span and depth-tested; what a pixel nearer than the z-buffer
    does is the pass's own.

    One function with a flag rather than a skeleton that calls a fragment function per pixel
    (or is called per face): numba's inlining binds every array argument to a new reference,
    and that reference counting per pixel or per face made the kernel 2.5 to 5 times slower.
    Here the arrays cross once per pass. ``blend`` is a constant at both call sites of this
    inlined function, so each copy compiles to its own pass alone (the kernel is as large and
    as fast as with the two hand-written loops it replaces).
    """
    H, W = depth.shape
    for f in range(faces.shape[0]):
        m = fmat[f]
        atest = params[m, P_ATEST]
        if blend:
            # Blended materials (alpha-tested ones too: their fringe below the test).
            if params[m, P_BLEND] <= 0.5:
                continue
        elif atest <= 0.0 and params[m, P_BLEND] > 0.5:
            continue  # only blended, never written to depth
        ok, area, xmin, xmax, ymin, ymax = _setup(scr, faces, f, W, H)
        if not ok:
            continue
        back = area > 0.0  # front faces have negative screen area (y down flips the winding)
        if back and params[m, P_CULL] > 0.5:
            continue
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        d0, d1, d2 = scr[i0, 2], scr[i1, 2], scr[i2, 2]
        q0, q1, q2 = scr[i0, 3], scr[i1, 3], scr[i2, 3]
        xy, sg, inv, tl, (A0, B0, C0, A1, B1, C1) = _edges(scr, i0, i1, i2, area)
        for py in range(ymin, ymax + 1):
            b0 = A0 * xmin + B0 * py + C0
            b1 = A1 * xmin + B1 * py + C1
            inside = False
            for px in range(xmin, xmax + 1):
                if px > xmin:
                    b0 += A0
                    b1 += A1
                out, b0, b1, b2 = _cover(b0, b1, px, py, xy, sg, inv, tl)
                if out:
                    if inside:
                        break  # convex: the span is over
                    continue
                inside = True
                dk = b0 * d0 + b1 * d1 + b2 * d2
                if dk <= depth[py, px]:
                    continue
                # Perspective-correct barycentrics. Pass 1 takes w0 = 1 - w1 - w2, as pass 2
                # rebuilds it from the stored pair; pass 3 normalises all three. They round
                # apart in the last bit, and the renders are pinned byte for byte
                # (tests/test_synth_versions.py), so each pass keeps its own.
                w0 = b0 * q0
                w1 = b1 * q1
                w2 = b2 * q2
                ws = w0 + w1 + w2
                w1 /= ws
                w2 /= ws
                if not blend:  # pass 1: the alpha test, then depth, face id, barycentrics
                    w0 = 1.0 - w1 - w2
                    if atest > 0.0:
                        u, v = _face_uv(uvs, f, w0, w1, w2)
                        if _alpha_at(tex, m, u, v) < atest:
                            continue
                    depth[py, px] = dk
                    fid[py, px] = -(f + 2) if back else f
                    bary[py, px, 0] = w1
                    bary[py, px, 1] = w2
                    continue
                # Pass 3: the texture's fractional alpha, shaded and blended over the colour.
                w0 /= ws
                u, v = _face_uv(uvs, f, w0, w1, w2)
                ta = _alpha_at(tex, m, u, v)
                if ta < BLEND_MIN or (atest > 0.0 and ta >= atest):
                    continue
                nx, ny, nz = _lerp3(normals, i0, i1, i2, w0, w1, w2)
                X, Y, Z = _lerp3(verts, i0, i1, i2, w0, w1, w2)
                for c in range(4):
                    mix[c] = w0 * vcol[i0, c] + w1 * vcol[i1, c] + w2 * vcol[i2, c]
                aof = _fragment_light(vvis, vao, i0, i1, i2, w0, w1, w2, lvis)
                if smap.shape[0] > 0:
                    lvis[0] = _pixel_light(smap, sp, X, Y, Z, nx, ny, nz)
                _shade(tex, params, m, back, u, v, nx, ny, nz, X, Y, Z, ortho, ldir, lcol, amb,
                       mix, rgba, lvis, vvis.shape[0] > 0 or smap.shape[0] > 0, aof)
                a = ta * (w0 * valpha[i0] + w1 * valpha[i1] + w2 * valpha[i2])
                color[py, px, 0] = a * rgba[0] + (1.0 - a) * color[py, px, 0]
                color[py, px, 1] = a * rgba[1] + (1.0 - a) * color[py, px, 1]
                color[py, px, 2] = a * rgba[2] + (1.0 - a) * color[py, px, 2]
                alpha[py, px] = a + (1.0 - a) * alpha[py, px]


@njit(cache=True)
def _raster_kernel(verts, normals, valpha, vcol, faces, uvs, fmat, tex, params, K, ortho, W, H,
                   ldir, lcol, amb, vvis, vao, smap, sp):
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    scr = _project(verts, fx, fy, cx, cy, ortho)
    F = faces.shape[0]
    depth = np.full((H, W), -np.inf, np.float64)
    fid = np.full((H, W), -1, np.int64)  # face id; back faces stored as -(f + 2)
    bary = np.zeros((H, W, 2), np.float32)
    color = np.zeros((H, W, 3), np.float32)
    alpha = np.zeros((H, W), np.float32)
    rgba = np.empty(4, np.float64)
    mix = np.zeros(4, np.float64)
    lvis = np.ones(ldir.shape[0], np.float64)
    use_vis = vvis.shape[0] > 0 or smap.shape[0] > 0

    # Pass 1: visibility (deferred shading: overdraw costs a depth compare).
    _scan_pass(False, scr, verts, normals, valpha, vcol, faces, uvs, fmat, tex,
               params, ortho, ldir, lcol, amb, depth, fid, bary, color, alpha, rgba, mix,
               vvis, vao, lvis, smap, sp)

    # Pass 2: shade visible pixels (premultiplied colour).
    mixed = np.zeros(F, np.bool_)  # faces with a colour mix on some vertex
    for f in range(F):
        mixed[f] = (vcol[faces[f, 0], 3] > 0.0 or vcol[faces[f, 1], 3] > 0.0
                    or vcol[faces[f, 2], 3] > 0.0)
    for py in range(H):
        for px in range(W):
            g = fid[py, px]
            if g == -1:
                continue
            back = g < -1
            f = -g - 2 if back else g
            m = fmat[f]
            w1 = bary[py, px, 0]
            w2 = bary[py, px, 1]
            w0 = 1.0 - w1 - w2
            i0 = faces[f, 0]
            i1 = faces[f, 1]
            i2 = faces[f, 2]
            u, v = _face_uv(uvs, f, w0, w1, w2)
            nx, ny, nz = _lerp3(normals, i0, i1, i2, w0, w1, w2)
            # View ray of the pixel (any point on it gives the same view vector).
            X = (px - cx) / fx
            Y = (py - cy) / fy
            if mixed[f]:
                for c in range(4):
                    mix[c] = w0 * vcol[i0, c] + w1 * vcol[i1, c] + w2 * vcol[i2, c]
            else:
                mix[3] = 0.0
            aof = _fragment_light(vvis, vao, i0, i1, i2, w0, w1, w2, lvis)
            if smap.shape[0] > 0:
                PX, PY, PZ = _lerp3(verts, i0, i1, i2, w0, w1, w2)
                lvis[0] = _pixel_light(smap, sp, PX, PY, PZ, nx, ny, nz)
            _shade(tex, params, m, back, u, v, nx, ny, nz, X, Y, 1.0, ortho, ldir, lcol, amb,
                   mix, rgba, lvis, use_vis, aof)
            a = w0 * valpha[i0] + w1 * valpha[i1] + w2 * valpha[i2]
            color[py, px, 0] = rgba[0] * a
            color[py, px, 1] = rgba[1] * a
            color[py, px, 2] = rgba[2] * a
            alpha[py, px] = a

    # Pass 3: fractional alpha of blended materials, in front of the z-buffer, no depth write.
    _scan_pass(True, scr, verts, normals, valpha, vcol, faces, uvs, fmat, tex,
               params, ortho, ldir, lcol, amb, depth, fid, bary, color, alpha, rgba, mix,
               vvis, vao, lvis, smap, sp)
    return color, alpha, depth, fid


def rasterize(verts_cam: np.ndarray, normals_cam: np.ndarray, vertex_alpha: np.ndarray,
              vertex_color: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
              face_mat: np.ndarray, textures: np.ndarray, mat_params: np.ndarray,
              K: np.ndarray, ortho: bool, width: int, height: int,
              light_dirs: np.ndarray, light_cols: np.ndarray, ambient: np.ndarray,
              light_visibility: np.ndarray | None = None,
              ambient_occlusion: np.ndarray | None = None,
              shadow_map: tuple[np.ndarray, np.ndarray] | None = None,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Render one packed mesh in camera coordinates.

    Shapes: ``verts_cam``, ``normals_cam`` ``(V, 3)``; ``vertex_alpha`` ``(V,)``;
    ``vertex_color`` ``(V, 4)`` (BGR + weight mixed into the albedo); ``faces``
    ``(F, 3)``; ``uvs`` ``(F, 3, 2)``; ``face_mat`` ``(F,)``; ``textures`` ``(T, S, S, 4)`` uint8
    BGRA; ``mat_params`` ``(T, 8)`` (columns ``P_*``); ``K`` = ``(fx, fy, cx, cy)``;
    ``light_dirs`` (toward the light, camera frame), ``light_cols`` ``(L, 3)``;
    ``ambient`` ``(3,)``. ``light_visibility`` ``(V, L)``: the share of each light that reaches
    each vertex (cast shadows, :mod:`asgpose.synth.shadows`); ``ambient_occlusion`` ``(V,)``:
    the share of the ambient that does. None for neither (every light reaches everywhere).
    ``shadow_map``: ``(depth, params)`` of the first light
    (:func:`asgpose.synth.shadows.shadow_map`), tested per pixel instead of per vertex (engine
    VERSION 11); it replaces that light's column of ``light_visibility``.

    Returns premultiplied BGR colour ``(H, W, 3)`` float32 (linear, may exceed 1), coverage
    ``(H, W)`` float32, the depth key ``(H, W)`` float64 (-inf = empty) and the face-id buffer
    ``(H, W)`` int64 (-1 empty, ``-(f + 2)`` for a back face).
    """
    f32 = np.float32
    return _raster_kernel(
        np.ascontiguousarray(verts_cam, f32), np.ascontiguousarray(normals_cam, f32),
        np.ascontiguousarray(vertex_alpha, f32), np.ascontiguousarray(vertex_color, f32),
        np.ascontiguousarray(faces, np.int32),
        np.ascontiguousarray(uvs, f32), np.ascontiguousarray(face_mat, np.int32),
        np.ascontiguousarray(textures, np.uint8), np.ascontiguousarray(mat_params, f32),
        np.ascontiguousarray(K, np.float64), bool(ortho), int(width), int(height),
        np.ascontiguousarray(light_dirs, f32).reshape(-1, 3),
        np.ascontiguousarray(light_cols, f32).reshape(-1, 3), np.ascontiguousarray(ambient, f32),
        _per_vertex(light_visibility, (0, len(np.atleast_2d(light_dirs)))),
        _per_vertex(ambient_occlusion, (0,)),
        *((np.zeros((0, 0), np.float64), np.zeros(0, np.float64)) if shadow_map is None else
          (np.ascontiguousarray(shadow_map[0], np.float64),
           np.ascontiguousarray(shadow_map[1], np.float64))),
    )


def _per_vertex(a: np.ndarray | None, empty: tuple[int, ...]) -> np.ndarray:
    """float32 contiguous ``a``, or an empty array of its rank (the kernel's "off")."""
    if a is None:
        return np.zeros(empty, np.float32)
    return np.ascontiguousarray(a, np.float32).reshape((-1,) + empty[1:])


@njit(cache=True)
def _depth_kernel(verts, faces, uvs, fmat, tex, params, K, W, H):
    scr = _project(verts, K[0], K[1], K[2], K[3], True)
    depth = np.full((H, W), -np.inf, np.float64)
    fid = np.full((H, W), -1, np.int64)
    bary = np.zeros((H, W, 2), np.float32)
    color = np.zeros((1, 1, 3), np.float32)
    alpha = np.zeros((1, 1), np.float32)
    rgba = np.empty(4, np.float64)
    mix = np.zeros(4, np.float64)
    ldir = np.zeros((0, 3), np.float32)
    none2 = np.zeros((0, 0), np.float32)
    none1 = np.zeros(0, np.float32)
    lvis = np.ones(0, np.float64)
    # Pass 1 alone: the same coverage, culling and alpha test as the image's visibility pass,
    # so a surface casts the shadow of exactly what the camera would see of it.
    _scan_pass(False, scr, verts, verts, none1, none2, faces, uvs, fmat, tex, params, True,
               ldir, ldir, none1, depth, fid, bary, color, alpha, rgba, mix, none2, none1, lvis,
               np.zeros((0, 0), np.float64), np.zeros(0, np.float64))
    return depth


def depth_map(verts: np.ndarray, faces: np.ndarray, uvs: np.ndarray, face_mat: np.ndarray,
              textures: np.ndarray, mat_params: np.ndarray, K: np.ndarray, width: int,
              height: int) -> np.ndarray:
    """Orthographic depth of a packed mesh seen along +z: ``(H, W)`` float64 key ``-z``
    (larger is nearer, -inf empty), pixel ``(fx x + cx, fy y + cy)`` with ``K = (fx, fy, cx,
    cy)``. Mesh arrays as :func:`rasterize`; only the visibility pass runs (no shading)."""
    return _depth_kernel(
        np.ascontiguousarray(verts, np.float32), np.ascontiguousarray(faces, np.int32),
        np.ascontiguousarray(uvs, np.float32), np.ascontiguousarray(face_mat, np.int32),
        np.ascontiguousarray(textures, np.uint8), np.ascontiguousarray(mat_params, np.float32),
        np.ascontiguousarray(K, np.float64), int(width), int(height))


@njit(cache=True)
def _occlusion_kernel(points, dirs, s_max, skip, verts, faces, uvs, fmat, tex, params, occludes,
                      s_min, ortho):
    P = points.shape[0]
    F = faces.shape[0]
    hit = np.zeros(P, np.bool_)
    # Screen-space bounds of each face (x/z, y/z; orthographic: x, y): a ray toward the camera
    # can only cross faces whose bounds contain its point's projection.
    box = np.empty((F, 4), np.float64)
    for f in range(F):
        lo_x = lo_y = np.inf
        hi_x = hi_y = -np.inf
        for c in range(3):
            i = faces[f, c]
            w = 1.0 if ortho else 1.0 / max(verts[i, 2], 1e-6)
            x, y = verts[i, 0] * w, verts[i, 1] * w
            lo_x, hi_x = min(lo_x, x), max(hi_x, x)
            lo_y, hi_y = min(lo_y, y), max(hi_y, y)
        box[f, 0], box[f, 1], box[f, 2], box[f, 3] = lo_x, lo_y, hi_x, hi_y
    for p in range(P):
        ox, oy, oz = points[p, 0], points[p, 1], points[p, 2]
        dx, dy, dz = dirs[p, 0], dirs[p, 1], dirs[p, 2]
        w = 1.0 if ortho else 1.0 / max(oz, 1e-6)
        sx, sy = ox * w, oy * w
        for f in range(F):
            if sx < box[f, 0] or sx > box[f, 2] or sy < box[f, 1] or sy > box[f, 3]:
                continue
            m = fmat[f]
            if not occludes[m]:
                continue
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            if i0 == skip[p] or i1 == skip[p] or i2 == skip[p]:
                continue
            # Moller-Trumbore: origin o, direction d, s in (s_min, s_max).
            e1x = verts[i1, 0] - verts[i0, 0]
            e1y = verts[i1, 1] - verts[i0, 1]
            e1z = verts[i1, 2] - verts[i0, 2]
            e2x = verts[i2, 0] - verts[i0, 0]
            e2y = verts[i2, 1] - verts[i0, 1]
            e2z = verts[i2, 2] - verts[i0, 2]
            px = dy * e2z - dz * e2y
            py = dz * e2x - dx * e2z
            pz = dx * e2y - dy * e2x
            det = e1x * px + e1y * py + e1z * pz
            if abs(det) < 1e-14:
                continue
            inv = 1.0 / det
            tx = ox - verts[i0, 0]
            ty = oy - verts[i0, 1]
            tz = oz - verts[i0, 2]
            u = (tx * px + ty * py + tz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx = ty * e1z - tz * e1y
            qy = tz * e1x - tx * e1z
            qz = tx * e1y - ty * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            s = (e2x * qx + e2y * qy + e2z * qz) * inv
            if s <= s_min or s >= s_max[p]:
                continue
            a_test = params[m, P_ATEST]
            if a_test > 0.0 or params[m, P_BLEND] > 0.0:
                w0 = 1.0 - u - v
                tu = w0 * uvs[f, 0, 0] + u * uvs[f, 1, 0] + v * uvs[f, 2, 0]
                tv = w0 * uvs[f, 0, 1] + u * uvs[f, 1, 1] + v * uvs[f, 2, 1]
                if _alpha_at(tex, m, tu, tv) < (a_test if a_test > 0.0 else 0.5):
                    continue
            hit[p] = True
            break
    return hit


def occluded(points_cam: np.ndarray, skip_vertex: np.ndarray, verts_cam: np.ndarray,
             faces: np.ndarray, uvs: np.ndarray, face_mat: np.ndarray, textures: np.ndarray,
             mat_params: np.ndarray, occluding_materials: np.ndarray, ortho: bool,
             tolerance: float) -> np.ndarray:
    """Which surface points are hidden from the camera by the mesh itself.

    A point is hidden when the segment from it to the camera (orthographic: along -z) crosses a
    triangle of an occluding material more than ``tolerance`` away from it, where the texture
    is opaque (alpha-tested and blended materials: their alpha cut, else 0.5). Faces that use
    the point's own vertex (``skip_vertex``; -1 for none) are ignored.

    Shapes: ``points_cam`` ``(P, 3)``, ``skip_vertex`` ``(P,)``; mesh arrays as
    :func:`rasterize`; ``occluding_materials`` ``(T,)`` bool. Returns ``(P,)`` bool.
    """
    pts = np.ascontiguousarray(points_cam, np.float64)
    if ortho:
        dirs = np.broadcast_to([0.0, 0.0, -1.0], pts.shape).copy()
        s_max = np.full(len(pts), np.inf)
    else:
        dist = np.linalg.norm(pts, axis=1)
        dirs = -pts / np.maximum(dist, 1e-12)[:, None]
        s_max = dist
    return _occlusion_kernel(
        pts, dirs, s_max, np.ascontiguousarray(skip_vertex, np.int64),
        np.ascontiguousarray(verts_cam, np.float64), np.ascontiguousarray(faces, np.int32),
        np.ascontiguousarray(uvs, np.float32), np.ascontiguousarray(face_mat, np.int32),
        np.ascontiguousarray(textures, np.uint8), np.ascontiguousarray(mat_params, np.float32),
        np.ascontiguousarray(occluding_materials, np.bool_), float(tolerance), bool(ortho))
