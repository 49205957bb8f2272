"""Fit MediaPipe's canonical face onto MakeHuman heads: the head frame of engine VERSION 5.

    /work/venv/bin/python experiments/head_frame_fit.py [--assets DIR] [--canonical OBJ]
        [--identities 40] [--write-table]

Reports, as (pitch, yaw, roll) degrees of MakeHuman's upright head in the canonical frame
(project convention: + pitch = that head looks up):

1. the base mesh: named pairs alone (all of them, and the range over subsets of 5 and 8 of
   the first nine), the dense fit with uniform weights and with MediaPipe's (1 above the nose
   base, 0.1 below), and the dense fit from inits turned 5 and 10 deg away (convergence);
2. MakeHuman's default human (the reference of the per-identity table);
3. ``--identities N`` val identities (seed 0): their own dense fits (the spread decides
   whether one fit for all is enough), against the table's first-order prediction.

``--write-table`` refits the reference head with each shape and macro target pushed
+-0.3 (about 3 min on one core) and writes ``asgpose/synth/head_frame_table.py``.
Needs the data pack (the canonical model is not part of the project).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from asgpose import geometry
from asgpose.synth import engine
from asgpose.synth import head_frame as hf
from asgpose.synth.makehuman import (
    DEFAULT_HUMAN,
    HeadRecipe,
    load_assets,
    macro_weights,
)

REPO = Path(__file__).resolve().parents[1]

#: MakeHuman's own axes (VERSION 4's frame): the fit is measured against them.
MAKEHUMAN_AXES = HeadRecipe(canonical_frame=False, chin="menton")
BARE = {"skin": None, "hair": "none", "eyebrows": None, "eye_color": None, "neck": "fade"}
SKIN_MATERIALS = [0, 2, 5]  # skin, lower skin, fading neck band (MakeHumanAssets.build)
STEP = 0.3  # target weight pushed each way for the table's central differences


def _r(v, nd: int = 3) -> list[float]:
    return [round(float(x), nd) for x in np.asarray(v).ravel()]


class Fitter:
    def __init__(self, assets: str, canonical: str | None) -> None:
        self.mh = load_assets(assets)
        self.can = hf.read_canonical_face(canonical)
        self.w_mp = hf.canonical_weights(self.can)
        BARE["skin"] = self.mh.skins[0]

    def head(self, weights: dict[str, float]):
        return self.mh.build(weights, BARE, recipe=MAKEHUMAN_AXES)

    def named_target(self, inst) -> np.ndarray:
        v = inst.vertices.astype(np.float64)
        return np.array([v[self.mh.named_vertex(m)] for _, _, m in hf.NAMED_CORRESPONDENCES])

    def surface(self, inst) -> hf.TriangleSurface:
        skin = inst.faces[np.isin(inst.face_material, SKIN_MATERIALS)]
        return hf.face_surface(inst.vertices, skin, self.mh.named_vertex("menton"))

    def fit(self, weights: dict[str, float], init: hf.Similarity | None = None,
            w: np.ndarray | None = None) -> hf.Similarity:
        inst = self.head(weights)
        w = self.w_mp if w is None else w
        if init is None:
            return hf.fit_canonical_face(self.can, self.named_target(inst), self.surface(inst),
                                         w)[1]
        return hf.icp_similarity(self.can, self.surface(inst), init, w)[0]


def base_report(f: Fitter) -> dict:
    inst = f.head({})
    tgt, surf = f.named_target(inst), f.surface(inst)
    ids = np.array([c for _, c, _ in hf.NAMED_CORRESPONDENCES])
    named = hf.fit_similarity(f.can[ids], tgt)
    subsets = [hf.pose_in_canonical_deg(hf.fit_similarity(f.can[ids[list(s)]], tgt[list(s)]).R)[0]
               for k in (5, 8) for s in itertools.combinations(range(9), k)]
    out = {"named_pairs": _r(hf.pose_in_canonical_deg(named.R)),
           "named_subset_pitch_range": _r([min(subsets), max(subsets)])}
    for name, w in (("uniform", np.ones(len(f.can))), ("mediapipe", f.w_mp)):
        _, dense, rms = hf.fit_canonical_face(f.can, tgt, surf, w)
        starts = []
        for d in (-10, -5, 5, 10):
            turn = geometry.to_camera_orientation(geometry.euler_deg_to_matrix([d, d / 2, -d / 2]))
            fit, _ = hf.icp_similarity(f.can, surf, hf.Similarity(named.scale, named.R @ turn,
                                                                   named.t), w)
            starts.append(hf.pose_in_canonical_deg(fit.R))
        out[f"dense_{name}"] = {"pose": _r(hf.pose_in_canonical_deg(dense.R)),
                                "scale": round(dense.scale, 4), "rms_mm": round(rms * 1e3, 2),
                                "from_turned_inits": [_r(p, 2) for p in starts]}
    return out


def write_module(path: Path, pose: np.ndarray, ref_w: dict[str, float],
                 turns: dict[str, np.ndarray]) -> int:
    """Write the table module; returns the number of targets kept."""
    kept = {k: tuple(round(float(x), 4) for x in om) for k, om in sorted(turns.items())
            if np.abs(om).max() >= 0.005}  # below 0.005 deg per unit weight: no effect
    lines = [
        '"""Generated by ``experiments/head_frame_fit.py --write-table``: do not edit.',
        "",
        "The canonical face's dense fit (MediaPipe weights) on MakeHuman's default human, and how",
        "each shape and macro target turns it: rotation vectors, degrees per unit of target",
        f"weight, in the head frame's axes (central differences, +-{STEP}). Targets turning it",
        "less than 0.005 deg per unit are left out. The fit's own noise is left in (up to 0.1 deg",
        "of yaw and roll per unit on targets that should turn pitch only): imposing left/right",
        "symmetry made the table follow the identities' own fits worse in yaw (0.17 against 0.10",
        "deg RMS), since several targets are not symmetric (nose-trans-in, head-scale-depth).",
        "Derived from the CC0 MakeHuman targets and the canonical model's geometry (DATA.md",
        "rule 1); no canonical vertex is stored.",
        '"""',
        "",
        f"REFERENCE_POSE_DEG = ({pose[0]:.4f}, {pose[1]:.4f}, {pose[2]:.4f})",
        "REFERENCE_WEIGHTS: dict[str, float] = {",
        *[f'    "{k}": {v!r},' for k, v in sorted(ref_w.items())],
        "}",
        "TURNS_DEG: dict[str, tuple[float, float, float]] = {",
        *[f'    "{k}": ({v[0]}, {v[1]}, {v[2]}),' for k, v in kept.items()],
        "}",
        "",
    ]
    path.write_text("\n".join(lines))
    return len(kept)


def write_table(f: Fitter, path: Path) -> dict:
    """Refit the reference head with each target pushed +-STEP; write the table module."""
    ref_w = macro_weights(**DEFAULT_HUMAN)
    t0 = time.time()
    ref = f.fit(ref_w)
    turns = {}
    names = sorted(k for k in f.mh.targets if k in f.mh.shape_targets
                   or k.startswith("macrodetails/"))
    for k in names:
        plus = f.fit({**ref_w, k: ref_w.get(k, 0.0) + STEP}, ref)
        minus = f.fit({**ref_w, k: ref_w.get(k, 0.0) - STEP}, ref)
        turns[k] = np.degrees(geometry.so3_log(plus.R @ minus.R.T)) / (2 * STEP)
    pose = hf.pose_in_canonical_deg(ref.R)
    kept = write_module(path, pose, ref_w, turns)
    return {"reference_pose": _r(pose), "targets": len(names), "kept": kept,
            "seconds": round(time.time() - t0, 1)}


def identities_report(f: Fitter, n: int) -> dict:
    ref = f.fit(macro_weights(**DEFAULT_HUMAN))
    base = hf.pose_in_canonical_deg(f.fit({}).R)
    fits, pred = [], []
    for i in range(n):
        rng = np.random.Generator(np.random.PCG64(engine.identity_seed_sequence(0, i, "val")))
        w, _ = f.mh.sample_weights(rng)
        shape = {k: v for k, v in w.items() if not k.startswith("expression/")}
        fits.append(hf.pose_in_canonical_deg(f.fit(shape, ref).R))
        pred.append(hf.pose_in_canonical_deg(hf.canonical_fit_rotation(shape)))
    fits, pred = np.array(fits), np.array(pred)
    err = pred - fits
    return {"n": n, "base_mesh_pose": _r(base),
            "own_fit_mean": _r(fits.mean(0), 2), "own_fit_std": _r(fits.std(0), 2),
            "own_fit_min": _r(fits.min(0), 2), "own_fit_max": _r(fits.max(0), 2),
            "table_minus_fit_mean": _r(err.mean(0), 2), "table_minus_fit_std": _r(err.std(0), 2),
            "table_minus_fit_max_abs": _r(np.abs(err).max(0), 2),
            "base_minus_fit_rms": _r(np.sqrt(((base - fits) ** 2).mean(0)), 2),
            "table_minus_fit_rms": _r(np.sqrt((err ** 2).mean(0)), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default=os.environ.get("ASGPOSE_ASSETS"))
    ap.add_argument("--canonical", default=None, help="canonical_face_model.obj")
    ap.add_argument("--identities", type=int, default=40)
    ap.add_argument("--write-table", action="store_true")
    a = ap.parse_args()
    if not a.assets:
        sys.exit("no assets: pass --assets or set ASGPOSE_ASSETS")
    f = Fitter(a.assets, a.canonical)
    report = {"base_mesh": base_report(f)}
    if a.write_table:
        report["table"] = write_table(f, REPO / "asgpose" / "synth" / "head_frame_table.py")
        import importlib

        importlib.reload(sys.modules["asgpose.synth.head_frame_table"])
        importlib.reload(hf)
    if a.identities:
        report["val_identities"] = identities_report(f, a.identities)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
