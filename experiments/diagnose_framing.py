"""How much of a model's real-face yaw error comes from the crop framing.

    python experiments/diagnose_framing.py CHECKPOINT [--data ../shared/data/aflw-yaw-val]
        [--n 1500] [--zooms 1.2 1.47] [--shifts]

The aflw-yaw-val crops are tighter than the project's protocol/runtime crop: their face-point
box is about 0.66 of the crop, against 1/2.2 = 0.45 for ``crop.landmark_crop_box`` (margin
0.6). This evaluates the same images as given (the whole 120 px crop, the bar's protocol) and
zoomed out by 1.2 and 1.47 (= 0.66 / 0.45: the runtime framing), padding black as
``crop.crop`` does at a frame border, or replicating the border. If zooming out helps, the
model has not learnt the tighter framing: train with smaller zooms. ``--zooms`` below 1 crop
the central part instead (tighter than given). ``--shifts S ...`` moves the crop sideways by
S of its side, toward the nose for S > 0 (the side the labelled yaw turns the face to; black
where it leaves the image): a model that learnt another centring at profile prefers a shift.
It also reports the whole crop with flip averaging (the prediction of the mirrored crop,
mirrored back, averaged in). Validation data only.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import cv2
import numpy as np
import torch

from asgpose import crop as crop_mod
from asgpose import geometry, preprocess
from asgpose.models import load_checkpoint

REPO = Path(__file__).resolve().parents[1]


def print_face_box_fraction(rows: list[dict[str, str]], crop_side: float = 120.0) -> None:
    """Median longer side of the visible-landmark box over the crop side, by |yaw| bin."""
    yaw = np.array([float(r["yaw_deg"]) for r in rows])
    frac = np.empty(len(rows))
    for i, r in enumerate(rows):
        pts = np.array([(float(r[f"lm{k:02d}_x"]), float(r[f"lm{k:02d}_y"]))
                        for k in range(1, 22) if r[f"lm{k:02d}_x"] and r[f"lm{k:02d}_y"]])
        frac[i] = np.ptp(pts, axis=0).max() / crop_side
    bins = [(0, 30), (30, 60), (60, 100)]
    parts = [f"{lo}-{hi}: {np.median(frac[(abs(yaw) >= lo) & (abs(yaw) < hi)]):.2f}"
             for lo, hi in bins]
    print(f"face-point box / crop side (median, {len(rows)} crops): all {np.median(frac):.2f}; "
          f"by |yaw| {', '.join(parts)}; the protocol crop has 1/2.2 = 0.45")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "aflw-yaw-val")
    ap.add_argument("--n", type=int, default=1500, help="first N images of labels.csv")
    ap.add_argument("--zooms", type=float, nargs="+", default=[1.2, 1.47],
                    help="crop side / given side; > 1 zooms out (padding), < 1 crops tighter")
    ap.add_argument("--shifts", type=float, nargs="*", default=[],
                    help="sideways crop shifts, fractions of the side, + toward the nose")
    args = ap.parse_args()
    if any(z <= 0 for z in args.zooms):
        raise SystemExit("diagnose_framing: --zooms must be positive")
    torch.set_num_threads(1)
    model, _ = load_checkpoint(args.checkpoint)
    model.eval()
    size = int(model.config["input_size"])
    all_rows = list(csv.DictReader(open(args.data / "labels.csv", newline="")))
    print_face_box_fraction(all_rows)
    rows = all_rows[: args.n]
    yaw = np.array([float(r["yaw_deg"]) for r in rows])
    images = [cv2.imread(str(args.data / "AFLW_GT_crop" / r["name"])) for r in rows]

    flip = np.diag([-1.0, 1.0, 1.0])

    def matrices(crops: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.from_numpy(preprocess.to_input(crops))
            return model(x)["matrix"].double().numpy()

    def run(frame, flip_average: bool = False) -> str:
        preds = []
        for i in range(0, len(images), 100):
            crops = np.stack([frame(im, y) for im, y in zip(images[i:i + 100], yaw[i:i + 100],
                                                           strict=True)])
            M = matrices(crops)
            if flip_average:
                # The mirrored crop's prediction, mirrored back (F M F), averaged in.
                M = 0.5 * (M + flip @ matrices(np.ascontiguousarray(crops[:, :, ::-1])) @ flip)
            preds.append(geometry.matrix_to_euler_deg(geometry.nearest_rotation(M))[:, 1])
        p = np.concatenate(preds)
        e = np.abs(p - yaw)
        slope = np.polyfit(yaw, p, 1)[0]
        return (f"yaw MAE {e.mean():6.2f} | |yaw|<30: {e[np.abs(yaw) < 30].mean():6.2f} | "
                f"|yaw|>=60: {e[np.abs(yaw) >= 60].mean():6.2f} | slope {slope:.2f}")

    def whole(im, _yaw=0.0):
        return crop_mod.crop(im, np.array([0, 0, im.shape[1], im.shape[0]], float), size)

    print(f"{args.checkpoint}: {len(rows)} images of {args.data}")
    print("whole crop (the bar's protocol)  ", run(whole))
    print("whole crop, flip-averaged        ", run(whole, flip_average=True))
    for z in args.zooms:
        def black(im, _yaw=0.0, z=z):
            a = im.shape[1] * (z - 1) / 2
            return crop_mod.crop(im, np.array([-a, -a, im.shape[1] + a, im.shape[0] + a]), size)

        def replicate(im, _yaw=0.0, z=z):
            a = int(round(im.shape[1] * (z - 1) / 2))
            big = cv2.copyMakeBorder(im, a, a, a, a, cv2.BORDER_REPLICATE)
            return crop_mod.crop(big, np.array([0, 0, big.shape[1], big.shape[0]], float), size)

        if z < 1:
            print(f"zoomed in x{z}                   ", run(black))
            continue
        print(f"zoomed out x{z}, black border    ", run(black))
        print(f"zoomed out x{z}, replicated      ", run(replicate))
    for sh in args.shifts:
        def shifted(im, y, sh=sh):
            # Positive yaw turns the face toward the image's left (-x): the nose is there.
            dx = -np.sign(y) * sh * im.shape[1]
            return crop_mod.crop(im, np.array([dx, 0, im.shape[1] + dx, im.shape[0]]), size)

        print(f"shifted {sh:+.2f} toward the nose   ", run(shifted))


if __name__ == "__main__":
    main()
