"""Give an exported pose model a face-points head on its frozen features, for its confidence.

    python -m asgexport.points MODEL.onnx --train RENDERS [RENDERS ...] --data SYNTH_VAL \
        --out OUT.onnx [--hidden 512] [--members 3] [--epochs 40] [--threads 0] [--seed 0]

1. Runs every ``--train`` render and its mirror through ``MODEL`` as the runtime runs it (the
   crop, its preprocessing) and keeps the pooled backbone features (the ``Flatten`` after the
   ``GlobalAveragePool``).
2. Fits :func:`asgpose.points_head.fit_head` on them: the 21 face points of each render.
3. Fits the rigid template (:func:`asgpose.points_head.fit_template`) to ``--data``'s exact
   points under their true orientations.
4. Splices the head into the graph after the features (``Gemm, Relu, Gemm, Reshape``: a new
   output ``points`` ``(B, 21, 2)``) and stores the template as ``asgpose.points_template``. The
   ``matrix`` and ``asg`` outputs are computed by the same nodes as before, bit for bit.
5. Measures the confidence tables again on ``--data`` (``asgexport.confidence``), now with the
   third, ``points_residual``, and writes ``OUT`` atomically (never over ``MODEL``).

Renders only: no real image fits anything here. The ``--data`` split must not be one of the
``--train`` splits (its identities are disjoint by construction when it is a val split).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from asgpose.errors import UserError

#: The metadata key of the rigid template (docs/ARCHITECTURE.md, ONNX contract).
TEMPLATE_KEY = "asgpose.points_template"
#: Significant digits of the template's coordinates in the metadata.
DIGITS = 9


class PointsError(UserError):
    """A failure of this tool a user can cause (bad model, data, or output path)."""


def features_tensor(graph) -> str:
    """The pooled features: the output of the one ``Flatten`` fed by a ``GlobalAveragePool``."""
    pooled = {o for n in graph.node if n.op_type == "GlobalAveragePool" for o in n.output}
    found = [n.output[0] for n in graph.node
             if n.op_type == "Flatten" and n.input and n.input[0] in pooled]
    if len(found) != 1:
        raise PointsError(f"expected one Flatten after a GlobalAveragePool, found {len(found)}")
    return found[0]


class FeatureRunner:
    """``MODEL`` in onnxruntime with the pooled features as a second output; crops are
    preprocessed by the runtime's own estimator."""

    def __init__(self, model: Path, threads: int = 0) -> None:
        import onnx
        import onnxruntime as ort
        from asgapp.errors import AppError
        from asgapp.estimator import PoseEstimator

        try:
            self.estimator = PoseEstimator(model, threads=threads, flip_average=False)
        except AppError as e:
            raise PointsError(e.message) from e
        proto = onnx.load(str(model))
        self.name = features_tensor(proto.graph)
        proto.graph.output.append(onnx.helper.make_tensor_value_info(
            self.name, onnx.TensorProto.FLOAT, None))
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
        self.session = ort.InferenceSession(proto.SerializeToString(), opts,
                                            providers=["CPUExecutionProvider"])
        self.size = self.estimator.input_size

    def run(self, crops_bgr: np.ndarray, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """``(N, S, S, 3)`` -> features of the crops and of their mirrors, ``(N, C)`` each."""
        F, Fm = [], []
        for lo in range(0, len(crops_bgr), batch):
            x = self.estimator.to_input(crops_bgr[lo:lo + batch])
            k = len(x)
            both = np.concatenate([x, np.ascontiguousarray(x[..., ::-1])])
            f = self.session.run([self.name], {"input": both})[0].reshape(2 * k, -1)
            F.append(f[:k])
            Fm.append(f[k:])
        return np.concatenate(F).astype(np.float64), np.concatenate(Fm).astype(np.float64)


def read_renders(data: Path, size: int, fmt: str = "csv"):
    """``(records, crops (N, S, S, 3), normalised points (N, 21, 2))`` of a render split."""
    from asgpose import crop
    from asgpose.datasets import read_dataset
    from asgpose.datasets.records import load_image
    from asgpose.face_points import AFLW21_NAMES
    from asgpose.points_head import normalised_points

    if not data.is_dir():
        raise PointsError(f"data not found: {data}")
    recs = read_dataset(data, fmt)
    if not recs or any(r.points is None or len(r.points) != len(AFLW21_NAMES) for r in recs):
        raise PointsError(f"{data}: every record needs its {len(AFLW21_NAMES)} face points "
                          "(renders of asgpose synth)")
    crops = []
    for r in recs:
        img = load_image(r)
        if img.shape[:2] != (size, size):
            raise PointsError(f"{data}: {r.image} is not a {size} x {size} render")
        crops.append(crop.crop(img, crop.box_or_image(r.box, img), size))
    return recs, np.stack(crops), normalised_points(np.stack([r.points for r in recs]), size)


def splice(proto, head, feature_name: str, template: np.ndarray, source: str) -> None:
    """Add the head after ``feature_name`` as the output ``points`` ``(B, K, 2)`` and the
    template as :data:`TEMPLATE_KEY`, in place. Nothing on the other outputs' paths changes."""
    from asgexport.onnx_meta import set_metadata
    from onnx import TensorProto, helper, numpy_helper

    if any(o.name == "points" for o in proto.graph.output):
        raise PointsError("the model has a 'points' output already")
    k = len(template)
    f32 = np.float32
    proto.graph.initializer.extend([
        numpy_helper.from_array(head.w1.astype(f32), "points_head.w1"),
        numpy_helper.from_array(head.b1.astype(f32), "points_head.b1"),
        numpy_helper.from_array(head.w2.astype(f32), "points_head.w2"),
        numpy_helper.from_array(head.b2.astype(f32), "points_head.b2"),
        numpy_helper.from_array(np.array([-1, k, 2], np.int64), "points_head.shape")])
    proto.graph.node.extend([
        helper.make_node("Gemm", [feature_name, "points_head.w1", "points_head.b1"],
                         ["points_head/h"], transB=1, name="points_head/Gemm_1"),
        helper.make_node("Relu", ["points_head/h"], ["points_head/r"], name="points_head/Relu"),
        helper.make_node("Gemm", ["points_head/r", "points_head.w2", "points_head.b2"],
                         ["points_head/p"], transB=1, name="points_head/Gemm_2"),
        helper.make_node("Reshape", ["points_head/p", "points_head.shape"], ["points"],
                         name="points_head/Reshape")])
    proto.graph.output.append(helper.make_tensor_value_info("points", TensorProto.FLOAT,
                                                            ["batch", k, 2]))
    xyz = [float(f"{v:.{DIGITS}g}") for v in np.asarray(template, np.float64).reshape(-1)]
    meta = {m.key: m.value for m in proto.metadata_props}
    outputs = meta.get("asgpose.outputs", "")
    note = ("points: (B,21,2) the 21 AFLW-like face points (asgpose.face_points) in normalised "
            "crop coordinates, from a head on the frozen features; their residual from "
            "asgpose.points_template is the confidence's third score")
    set_metadata(proto, {TEMPLATE_KEY: json.dumps({"xyz": xyz, "points": "aflw21",
                                                   "source": source},
                                                  separators=(",", ":")),
                         "asgpose.outputs": f"{outputs}; {note}" if outputs else note})


def add_points_head(model: Path, train: list[Path], data: Path, out: Path, hidden: int = 512,
                    members: int = 3, epochs: int = 40, threads: int = 0, seed: int = 0,
                    log=print) -> dict:
    """Steps 1-5 of the module docstring; returns the figures it printed."""
    import onnx
    from asgexport.confidence import add_confidence_tables, describe
    from asgexport.onnx_meta import save_model_atomic

    from asgpose import geometry
    from asgpose.points_head import fit_head, fit_template

    model, out, data = Path(model), Path(out), Path(data)
    if not model.is_file():
        raise PointsError(f"model not found: {model}")
    if out.exists() and out.resolve() == model.resolve():
        raise PointsError(f"--out {out} is the input model")
    if any(Path(t).resolve() == data.resolve() for t in train):
        raise PointsError(f"--data {data} is one of the --train splits")
    t0 = time.time()
    runner = FeatureRunner(model, threads)
    S = runner.size
    F, Fm, U = [], [], []
    for t in train:
        _, crops, u = read_renders(Path(t), S)
        f, fm = runner.run(crops)
        F.append(f)
        Fm.append(fm)
        U.append(u)
        log(f"{Path(t).name}: {len(u)} renders ({time.time() - t0:.0f} s)")
    head = fit_head(np.concatenate(F), np.concatenate(Fm), np.concatenate(U), hidden, members,
                    epochs, seed)
    vrecs, vcrops, vu = read_renders(data, S)
    vf, _ = runner.run(vcrops)
    err_px = float(np.linalg.norm(head.points(vf) - vu, axis=-1).mean() * S / 2)
    X, rms = fit_template(vu, geometry.to_camera_orientation(np.stack([r.R for r in vrecs])))
    log(f"head: {members} x {hidden} hidden, {len(np.concatenate(U))} renders x 2; "
        f"{data.name}: point error {err_px:.2f} px, template RMS {rms * S / 2:.2f} px "
        f"({time.time() - t0:.0f} s)")
    proto = onnx.load(str(model))
    splice(proto, head, runner.name, X, describe(data, "csv"))
    with tempfile.TemporaryDirectory() as tmp:
        staged = save_model_atomic(proto, Path(tmp) / "points.onnx")
        tables = add_confidence_tables(staged, data, out, threads=threads)
    return {"train": [Path(t).name for t in train], "renders": int(sum(len(u) for u in U)),
            "hidden": hidden, "members": members, "epochs": epochs, "seed": seed,
            "val_point_error_px": err_px, "template_rms_px": rms * S / 2,
            "points_residual_median": tables["points_residual"][len(
                tables["points_residual"]) // 2]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m asgexport.points",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("model", type=Path, help="the ONNX pose model")
    ap.add_argument("--train", type=Path, nargs="+", required=True,
                    help="render splits (asgpose synth) to fit the head on")
    ap.add_argument("--data", type=Path, required=True,
                    help="the synthetic validation split: the template and the tables")
    ap.add_argument("--out", type=Path, required=True, help="the ONNX file to write")
    ap.add_argument("--hidden", type=int, default=512, help="hidden width per member")
    ap.add_argument("--members", type=int, default=3, help="members averaged (seeds)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime threads (0: its own)")
    a = ap.parse_args(argv)
    from asgpose.cli_errors import run_tool

    def run() -> None:
        got = add_points_head(a.model, a.train, a.data, a.out, a.hidden, a.members, a.epochs,
                              a.threads, a.seed)
        print(f"{a.out}: points head and {TEMPLATE_KEY} added: {json.dumps(got)}")

    return run_tool(run, (ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
