"""Face proportions of the renders against the canonical face's, by engine version and pitch.

    /work/venv/bin/python experiments/face_proportions.py [--assets DIR] [--identities 60]
        [--seed 0] [--versions 4 5] [--canonical OBJ]

For each version, ``--identities`` val identities (``--seed``, default 0) are placed at true
(label) pitch -10, -5, 0, +5, +10 with yaw and roll 0, each under a camera drawn as the engine
draws them (``scene.sample_camera``; the same camera for every version, so the comparison is
paired), and their face points projected as a render projects them (``render.face_points_2d``; no
rasterisation). On each view, along the image direction perpendicular to the eye line:

    nose ratio  = (nose tip - eye line) / (chin - eye line)
    mouth ratio = (mouth centre - eye line) / (chin - eye line)

with the eye line through the two eye centres. The canonical face (MediaPipe's model; needs
the data pack) is projected orthographically at the same pitches: eye centres = the corners'
midpoints (33, 133; 263, 362), nose tip 1, mouth = midpoint of the lips' inner edges (13, 14),
chin 152; at pitch 0 that is 0.312 and 0.573, the issue's figures. Prints a JSON report and
a Markdown table (mean, with the 10th-90th percentiles at pitch 0). No real image is used.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from asgpose import geometry
from asgpose.synth import engine, scene
from asgpose.synth.mesh import AFLW21_NAMES
from asgpose.synth.render import face_points_2d, place_head

PITCHES = (-10.0, -5.0, 0.0, 5.0, 10.0)
POINTS = ("right_eye_center", "left_eye_center", "nose_tip", "mouth_center", "chin")
#: Canonical vertex ids: eye centres as corner pairs, nose tip, mouth (two lip points), chin.
CANONICAL_IDS = {"right_eye": (33, 133), "left_eye": (263, 362), "nose_tip": (1,),
                 "mouth": (13, 14), "chin": (152,)}


def ratios(eye_r: np.ndarray, eye_l: np.ndarray, nose: np.ndarray, mouth: np.ndarray,
           chin: np.ndarray) -> tuple[float, float]:
    """2-D points (x right, y down) -> (nose ratio, mouth ratio), along the face's down
    direction (perpendicular to the eye line)."""
    u = (eye_l - eye_r) / np.linalg.norm(eye_l - eye_r)  # image right for an upright face
    down = np.array([-u[1], u[0]])
    eye = 0.5 * (eye_r + eye_l)
    depth = float((chin - eye) @ down)
    return float((nose - eye) @ down) / depth, float((mouth - eye) @ down) / depth


def render_ratios(assets: str, version: str, identities: int, seed: int = 0) -> np.ndarray:
    """``(identities, len(PITCHES), 2)`` nose and mouth ratios of the renders' face points."""
    heads = engine.HeadSource(assets, cache_size=1, version=version)
    idx = [AFLW21_NAMES.index(k) for k in POINTS]
    out = np.full((identities, len(PITCHES), 2), np.nan)
    for i in range(identities):
        inst = heads.get(seed, i, "val")
        for j, pitch in enumerate(PITCHES):
            # The camera depends on (identity, pitch) only: the same for every version.
            rng = np.random.default_rng([0xFACE, i, j])
            cam, t = scene.sample_camera(rng)
            R = geometry.euler_deg_to_matrix([pitch, 0.0, 0.0])
            Q, t = place_head(inst, R, cam, t, pose_frame="apparent")
            p = face_points_2d(inst, Q, t, cam)[idx]
            if np.isfinite(p).all():
                out[i, j] = ratios(*p)
    return out


def canonical_ratios(path: str | None) -> np.ndarray | None:
    """``(len(PITCHES), 2)`` of the canonical face (orthographic), or None without it."""
    from asgpose.synth.head_frame import read_canonical_face

    try:
        c = read_canonical_face(path)  # head frame: x left, y down, z back
    except FileNotFoundError:
        return None
    out = []
    for pitch in PITCHES:
        Q = geometry.to_camera_orientation(geometry.euler_deg_to_matrix([pitch, 0.0, 0.0]))
        x = c @ Q.T
        pt = {k: x[list(v), :2].mean(axis=0) for k, v in CANONICAL_IDS.items()}
        out.append(ratios(pt["right_eye"], pt["left_eye"], pt["nose_tip"], pt["mouth"],
                          pt["chin"]))
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS"))
    ap.add_argument("--identities", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0, help="dataset seed of the val identities")
    ap.add_argument("--versions", nargs="+", default=list(engine.ENGINE_VERSIONS))
    ap.add_argument("--canonical", default=None, help="canonical_face_model.obj")
    a = ap.parse_args()
    if not a.assets:
        sys.exit("no assets: pass --assets or set ASGPOSE_ASSETS")
    report: dict = {"pitches": PITCHES, "identities": a.identities, "split": "val",
                    "seed": a.seed}
    can = canonical_ratios(a.canonical)
    if can is not None:
        report["canonical"] = {"nose": can[:, 0].round(4).tolist(),
                               "mouth": can[:, 1].round(4).tolist()}
    rows = []
    for v in a.versions:
        r = render_ratios(a.assets, v, a.identities, a.seed)
        mean = np.nanmean(r, axis=0)
        p0 = PITCHES.index(0.0)
        lo, hi = np.nanpercentile(r[:, p0], [10, 90], axis=0)
        report[f"v{v}"] = {"nose": mean[:, 0].round(4).tolist(),
                           "mouth": mean[:, 1].round(4).tolist(),
                           "pitch0_p10_p90": {"nose": [round(lo[0], 4), round(hi[0], 4)],
                                              "mouth": [round(lo[1], 4), round(hi[1], 4)]},
                           "views": int(np.isfinite(r[..., 0]).sum())}
        rows.append((f"renders v{v}", mean, (lo, hi)))
    print(json.dumps(report, indent=1))
    head = " | ".join(f"{p:+.0f}" for p in PITCHES)
    print(f"\n| ratio | source | {head} | pitch 0, p10-p90 |")
    print("|---|---|" + "---|" * len(PITCHES) + "---|")
    for k, name in enumerate(("nose", "mouth")):
        for label, mean, (lo, hi) in rows:
            cells = " | ".join(f"{m:.3f}" for m in mean[:, k])
            print(f"| {name} | {label} | {cells} | {lo[k]:.3f}-{hi[k]:.3f} |")
        if can is not None:
            cells = " | ".join(f"{m:.3f}" for m in can[:, k])
            print(f"| {name} | canonical face | {cells} | |")


if __name__ == "__main__":
    main()
