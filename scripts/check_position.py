"""Head position error on the committed sample clip: the box-size estimate against PnP.

    python scripts/check_position.py [--model M.onnx] [--fov DEG] [--threads 2]

The clip's renderer placed each head centre (``asgpose.synth.video.plan_video`` with
``samples/README.md``'s arguments: the same draws, no rendering), so its ground truth has
the position even though ``samples/synth_clip.csv`` does not store it. Every face the runtime
finds is matched to the person whose projected head centre is nearest its box centre, then
both estimates of ``asgapp.camera`` are compared with that centre: ``head_position`` (box
height and an assumed face height) and ``head_position_pnp`` (the five landmarks, the
model's ``R`` and a five-point face). The focal length is the clip's true one unless
``--fov`` gives the horizontal field of view to assume instead (the runtime's default is 60
degrees; the clip's camera has 55 to 70). Needs the ``asgpose.synth`` modules (numpy and
OpenCV only for this part); reads no data outside the repository.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import asgapp
import numpy as np
from asgapp.camera import focal_from_fov, head_position, head_position_pnp

from asgpose.synth.video import plan_video

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "samples" / "synth_clip.mp4"
#: ``samples/README.md``'s ``asgpose synth-video`` arguments: seconds, fps, size, people, seed.
PLAN = (8.0, 10.0, (640, 480), 2, 21)


def measure(model: str | None, fov: float | None, threads: int
            ) -> tuple[float, dict[str, np.ndarray], np.ndarray]:
    """-> (focal used, method -> ``(N, 3)`` estimates, ``(N, 3)`` true head centres)."""
    plan = plan_video(*PLAN)
    w, h = PLAN[2]
    focal = plan.camera.fx if fov is None else focal_from_fov(w, fov)
    hp = asgapp.HeadPose(model, threads=threads, focal_px=focal, max_faces=2)
    est: dict[str, list[np.ndarray]] = {"box": [], "pnp": []}
    truth = []
    with hp.open_video(CLIP) as video:
        for fr in video:
            c = np.array([p.centre[fr.index] for p in plan.people])
            u = plan.camera.fx * c[:, 0] / c[:, 2] + plan.camera.cx
            for face in fr:
                k = int(np.argmin(np.abs(u - (face.box[0] + face.box[2]) / 2)))
                truth.append(c[k])
                est["box"].append(head_position(face.box[None], w, h, focal)[0])
                est["pnp"].append(head_position_pnp(face.landmarks[None], face.R[None], w, h,
                                                    focal)[0])
    return focal, {k: np.array(v) for k, v in est.items()}, np.array(truth)


def report(focal: float, est: dict[str, np.ndarray], truth: np.ndarray) -> list[str]:
    """One line per method: 3-D error in mm and in % of the distance, depth error in %."""
    dist = np.linalg.norm(truth, axis=1)
    lines = [f"{len(truth)} faces, focal {focal:.1f} px, true distance "
             f"{dist.min():.2f}-{dist.max():.2f} m"]
    for name, p in est.items():
        err = np.linalg.norm(p - truth, axis=1)
        dz = p[:, 2] / truth[:, 2] - 1
        # Across the ray: what the depth's error does not explain.
        side = np.linalg.norm(p[:, :2] - truth[:, :2] * (p[:, 2] / truth[:, 2])[:, None], axis=1)
        lines.append(
            f"{name:4s} across the ray median {1e3 * np.median(side):4.1f} mm; "
            f"3-D error median {1e3 * np.median(err):5.1f} mm "
            f"({100 * np.median(err / dist):4.1f} %), p90 {1e3 * np.percentile(err, 90):5.1f} mm, "
            f"max {1e3 * err.max():5.1f} mm ({100 * np.max(err / dist):4.1f} %); depth error "
            f"median {100 * np.median(dz):+5.1f} %, |median| {100 * np.median(np.abs(dz)):4.1f} %,"
            f" max |.| {100 * np.max(np.abs(dz)):4.1f} %")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="pose model .onnx (default: the shipped one)")
    ap.add_argument("--fov", type=float, default=None,
                    help="assumed horizontal field of view, degrees (default: the clip's focal)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    print("\n".join(report(*measure(a.model, a.fov, a.threads))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
