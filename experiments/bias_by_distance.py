"""How a model's yaw error depends on the camera distance (perspective), on renders.

    python experiments/bias_by_distance.py [--model M.onnx] [--distances 0.4 0.7 1 2 3]
                                       [--neck-follow 1] [--off-axis 0]
                                       [--identities 25] [--per-identity 10]

For each distance, the same validation identities and poses (|yaw| < 80, pitch N(0, 8), roll
N(0, 5)) are rendered with the head on the optical axis at that distance, the field of view
set so the head spans the same share of the frame, and cropped like aflw-yaw-val (the marked
points' box at 0.62 of the crop). Prints the signed yaw error (positive: turned too far) and
the MAE per |yaw| bin. A crop barely shows the perspective, so a model trained on one
distance range reads every face as seen from its typical distance: faces seen from farther
away than that look less turned to it. (The crop is rendered at the model's input size
whatever the distance, so a far face is not a blurred one: only the perspective changes.)

``--neck-follow F [F ...]``: also render each pose with the neck's base turned by only F of
the head's rotation (``render.body_orientation``; 1 = the neck turns with the head, as in the
training renders; 0 = a still torso facing the camera). A model that reads the neck as a
pose cue turns the twisted-neck renders less.

``--off-axis A [A ...]``: also place the head A degrees off the optical axis, horizontally,
on the side the face turns to for A > 0 (away from it for A < 0). The label is the apparent
pose either way; the crop of an off-axis head is also stretched, as the image plane is oblique
to the ray. Needs the MakeHuman assets (``--assets`` or
``$ASGPOSE_ASSETS``); renders only, no real data.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from asgpose import crop, evaluate, geometry
from asgpose.synth import engine
from asgpose.synth.camera import perspective_camera
from asgpose.synth.render import body_orientation, face_points_2d, place_head, render_head

REPO = Path(__file__).resolve().parents[1]
BINS = [(0, 30), (30, 60), (60, 80)]
#: aflw-yaw-val's marked-point box is ~0.62 of its crop; the protocol box puts it at 1 / 2.2.
AFLW_ZOOM = 0.45 / 0.62


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--assets", type=Path, default=Path(os.environ.get(
        "ASGPOSE_ASSETS", REPO.parent / "shared" / "assets" / "makehuman")))
    ap.add_argument("--distances", type=float, nargs="+", default=[0.4, 0.7, 1.0, 2.0, 3.0])
    ap.add_argument("--neck-follow", type=float, nargs="+", default=[1.0])
    ap.add_argument("--off-axis", type=float, nargs="+", default=[0.0])
    ap.add_argument("--identities", type=int, default=25)
    ap.add_argument("--per-identity", type=int, default=10)
    a = ap.parse_args()
    try:
        # As asgapp runs the file (its own flip-averaging default).
        pred = evaluate.as_run(evaluate.load_predictor(a.model, threads=1))
    except evaluate.EvalError as e:
        raise SystemExit(f"bias_by_distance: {e}") from None
    heads = engine.HeadSource(str(a.assets))
    size = int(pred.input_size)
    print(f"model {pred.description}; signed yaw error (+: turned too far) / MAE by |yaw|")
    print("distance  neck  off-axis  " + "  ".join(f"{f'{lo}-{hi}':>15s}" for lo, hi in BINS))
    for dist, follow, off in ((d, f, o) for d in a.distances for f in a.neck_follow
                              for o in a.off_axis):
        rng = np.random.default_rng(1)  # the same poses at every distance
        true, got = [], []
        for ident in range(a.identities):
            inst = heads.get(0, ident, "val")
            for _ in range(a.per_identity):
                side = rng.choice([-1.0, 1.0])
                ang = np.array([rng.normal(0, 8), side * rng.uniform(0, 80), rng.normal(0, 5)])
                fov = 2.0 * np.rad2deg(np.arctan(0.25 / dist))  # 0.5 m of scene across
                cam = perspective_camera(640, 480, fov)
                R = geometry.euler_deg_to_matrix(ang)
                # Positive yaw turns the face toward the image's left (-x).
                alpha = np.deg2rad(off) * (-side)
                t = dist * np.array([np.sin(alpha), 0.0, np.cos(alpha)])
                Q, t = place_head(inst, R, cam, t, "apparent")
                body = None if follow == 1.0 else body_orientation(Q, R, follow)
                pts = face_points_2d(inst, Q, t, cam, body)
                pts = pts[np.isfinite(pts).all(axis=1)]
                box = crop.expand_box(np.r_[pts.min(0), pts.max(0)], crop.LANDMARK_MARGIN)
                c, half = 0.5 * (box[:2] + box[2:]), 0.5 * (box[2:] - box[:2]) * AFLW_ZOOM
                r = render_head(inst, R, cam, size=size, t=t, crop_box=np.r_[c - half, c + half],
                                pose_frame="apparent", body=body)
                M = pred.predict(pred.to_input(r.image[None]))
                got.append(geometry.matrix_to_euler_deg(geometry.nearest_rotation(M))[0, 1])
                true.append(geometry.matrix_to_euler_deg(r.R)[1])
        t_, p_ = np.array(true), np.array(got)
        signed, err = (p_ - t_) * np.sign(t_), np.abs(p_ - t_)
        cells = []
        for lo, hi in BINS:
            m = (np.abs(t_) >= lo) & (np.abs(t_) < hi)
            cells.append(f"{signed[m].mean():+6.2f} / {err[m].mean():5.2f}")
        row = "  ".join(f"{c:>15s}" for c in cells)
        print(f"{dist:6.2f} m  {follow:4.2f}  {off:+6.1f}    {row}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
