"""Landmark vertices of MakeHuman's base mesh: found once per asset folder from its geometry,
the shape targets that move each feature, and where the eyebrow proxies sit.

Ids are of the base mesh (MakeHuman's, before the crop); :class:`asgpose.synth.makehuman.
MakeHumanAssets` maps them to instance vertices. MakeHuman's frame: x = subject's left, y up,
z forward, decimetres.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from asgpose.synth.mh_formats import Mhclo, fit_proxy

#: Tangent angle (deg below the horizontal) that finds VERSION 5's chin point, the lowest
#: front point of the chin that profiles still show (:func:`_chin_point`). 45 finds the
#: gnathion, the chin point of VERSION 4 and before, 4 mm above the chin's lowest front point
#: (10 deg) on the base mesh; 20 finds a point 2.4 mm below the gnathion that stays visible up
#: to |yaw| 80, where AFLW still marks the chin (10 and 15 deg: hidden from 70 and 80 deg).
MENTON_TANGENT_DEG = 20.0


def _target_peak(tz: Mapping[str, np.ndarray], name: str, coord: np.ndarray,
                 side: int | None = None) -> int:
    """Base vertex most displaced by target ``name`` (optionally on one side: sign of x)."""
    idx = tz[f"targets/{name}.index"].astype(np.int64)
    d = np.linalg.norm(tz[f"targets/{name}.vector"].astype(np.float64), axis=1)
    if side is not None:
        m = np.sign(coord[idx, 0]) == side
        idx, d = idx[m], d[m]
    return int(idx[np.argmax(d)])


def find_landmarks(coord: np.ndarray, fvert: np.ndarray, group: np.ndarray,
                   gid: dict[str, int], tz: Mapping[str, np.ndarray], brows: list[Mhclo]
                   ) -> dict:
    """Landmark vertex ids of the base mesh, from geometry and the targets that move them.

    - eye corners: peaks of the eye-corner targets (corner1 = outer, corner2 = inner);
    - mouth corners: peaks of ``mouth-angles-up``; nostril wings: peaks of ``nose-flaring``;
    - ear points: peaks of ``ear-lobe``; ear centres: mean of the ``ear-scale`` regions
      (the head centre is their midpoint);
    - nose tip: most forward vertex of the head;
    - chin: the midline point touched by a 45-degree down-forward tangent (gnathion);
      ``menton``: the one touched by a :data:`MENTON_TANGENT_DEG` tangent, low on the front
      of the chin (engine VERSION 5's chin face point, 2.4 mm lower on the base mesh);
    - ``subnasale``: the deepest point of the midline profile between nose tip and upper lip;
    - brows: from where the eyebrow proxies ``brows`` sit (:func:`brow_landmarks`);
    - eye centres: the eye-helper vertex nearest the front centre of the eyeball.
    """
    named: dict[str, int] = {}
    x, y, z = coord[:, 0], coord[:, 1], coord[:, 2]
    body_v = np.unique(fvert[group == gid["body"]])
    head_v = body_v[y[body_v] > 6.0]
    for side, s in (("left", 1), ("right", -1)):
        p = side[0]
        named[f"{side}_eye_outer"] = _target_peak(tz, f"eyes/{p}-eye-corner1-up", coord, s)
        named[f"{side}_eye_inner"] = _target_peak(tz, f"eyes/{p}-eye-corner2-up", coord, s)
        named[f"mouth_{side}"] = _target_peak(tz, "mouth/mouth-angles-up", coord, s)
        named[f"nose_{side}"] = _target_peak(tz, "nose/nose-flaring-incr", coord, s)
        named[f"{side}_ear"] = _target_peak(tz, f"ears/{p}-ear-lobe-incr", coord, s)
    named["nose_tip"] = int(head_v[np.argmax(z[head_v])])
    mid = head_v[(np.abs(x[head_v]) < 1e-3) & (y[head_v] < y[named["mouth_left"]])
                 & (z[head_v] > 0.9)]
    named["chin"] = int(mid[np.argmax(z[mid] - y[mid])])
    named["mouth_center"] = _mouth_center(coord, head_v, named)
    named["menton"] = _chin_point(coord, mid, MENTON_TANGENT_DEG)
    named["subnasale"] = _subnasale(coord, head_v, named)
    named.update(brow_landmarks(coord, head_v, brows))
    ears = {}
    for side, p in (("l", "l"), ("r", "r")):
        ears[f"ear_{side}"] = tz[f"targets/ears/{p}-ear-scale-incr.index"].astype(np.int64)
    eye_c = {}
    for side in ("l", "r"):
        # The helper vertex nearest the front centre of the eyeball (the pupil).
        hv = np.unique(fvert[group == gid[f"helper-{side}-eye"]])
        lo, hi = coord[hv].min(axis=0), coord[hv].max(axis=0)
        front = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]])
        eye_c[f"eye_center_{side}"] = int(hv[np.argmin(((coord[hv] - front) ** 2).sum(1))])
    ids = set(named.values()) | set(eye_c.values())
    return {"named": named, "vertex_ids": sorted(ids), **ears, **eye_c}


def brow_landmarks(coord: np.ndarray, head_v: np.ndarray,
                    brows: list[Mhclo]) -> dict[str, int]:
    """Brow landmark vertex ids (of ``head_v``) from where the eyebrow proxies sit.

    AFLW's brow points lie on the hair of the brow: its inner and outer ends and the top of
    its middle. Each is the mean over all brow styles of the proxy's point, snapped to the
    nearest skin vertex of the head. (The first finder took the extremes of the region that
    the ``eyebrows-trans-up`` target moves; it spans the forehead, so the points landed on the
    nose bridge and high on the forehead: frontal eye centres 0.43 of the landmark box below
    its top against AFLW's 0.17, ``experiments/compare_domains.py``; every crop was centred on the
    forehead.)
    """
    if not brows:
        raise FileNotFoundError("no eyebrow proxy (eyebrows/NAME/NAME.mhclo + .png): the brow "
                                "landmarks are placed from them")
    ends: dict[str, list[np.ndarray]] = {}
    for clo in brows:
        p = fit_proxy(clo, coord)
        for side, s in (("left", 1), ("right", -1)):
            q = p[np.sign(p[:, 0]) == s]
            ax = np.abs(q[:, 0])
            xm = 0.5 * (ax.min() + ax.max())
            mid = q[np.abs(ax - xm) < 0.15 * (ax.max() - ax.min())]
            ends.setdefault(f"{side}_brow_inner", []).append(q[np.argmin(ax)])
            ends.setdefault(f"{side}_brow_outer", []).append(q[np.argmax(ax)])
            ends.setdefault(f"{side}_brow_center", []).append(mid[np.argmax(mid[:, 1])])
    named = {}
    for k, pts in ends.items():
        target = np.mean(pts, axis=0)
        named[k] = int(head_v[np.argmin(((coord[head_v] - target) ** 2).sum(axis=1))])
    return named


def _chin_point(coord: np.ndarray, mid: np.ndarray, tangent_deg: float) -> int:
    """The vertex of ``mid`` (midline chin candidates) touched by a line tilted
    ``tangent_deg`` down-forward from the horizontal, coming up from below: 45 gives the
    gnathion, small angles the lowest front point of the chin."""
    a = np.deg2rad(tangent_deg)
    return int(mid[np.argmax(coord[mid, 2] * np.sin(a) - coord[mid, 1] * np.cos(a))])


def _subnasale(coord: np.ndarray, head_v: np.ndarray, named: dict[str, int]) -> int:
    """The deepest (most backward) point of the outer midline profile between the nose tip
    and the front of the upper lip: where the nose meets the lip.

    Outer profile: no other midline vertex lies more than 3 mm in front of it within 2 mm
    of height (the insides of the lips and nostrils are on the midline too, 9 to 30 mm
    behind the skin; the profile itself is smooth at that scale).
    """
    y_tip, y_mouth = coord[named["nose_tip"], 1], coord[named["mouth_center"], 1]
    cand = head_v[(np.abs(coord[head_v, 0]) < 1e-3) & (coord[head_v, 2] > 0.9)]
    y, z = coord[cand, 1], coord[cand, 2]
    near = np.abs(y[:, None] - y[None, :]) < 0.02
    outer = ~(near & (z[None, :] > z[:, None] + 0.03)).any(axis=1)
    band = outer & (y < y_tip) & (y > y_mouth)
    # Stop at the front of the upper lip: the most forward outer point of the band's
    # lower half.
    low = band & (y < 0.5 * (y_tip + y_mouth))
    band &= y > y[low][np.argmax(z[low])]
    return int(cand[band][np.argmin(z[band])])


def _mouth_center(coord: np.ndarray, head_v: np.ndarray, named: dict[str, int]) -> int:
    """Midline body vertex nearest the midpoint of the mouth corners, in front of the lips."""
    target = 0.5 * (coord[named["mouth_left"]] + coord[named["mouth_right"]])
    cand = head_v[np.abs(coord[head_v, 0]) < 1e-3]
    d = np.abs(coord[cand, 1] - target[1]) - 0.5 * (coord[cand, 2] - target[2])
    return int(cand[np.argmin(d)])
