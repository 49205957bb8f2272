"""A model's confidence reference: quantile tables of its uncertainty scores on a synthetic
validation split, stored in the ONNX file as ``asgpose.confidence_quantiles``.

    python -m asgexport.confidence MODEL.onnx --data SYNTH_VAL --out MODEL_WITH_TABLES.onnx
                                   [--format csv] [--quantiles 101] [--threads 0] [--in-place]

Each crop runs as the runtime runs it by default (``asgapp.estimator.PoseEstimator``, the
file's own flip averaging; the crop is the record's protocol box, else the whole image, as
``asgpose eval`` crops it). The scores are ``1 - norm`` (``norm``: the mean column norm of the
raw matrix), the predicted ``|yaw|`` (degrees) and, for a model with a points head
(``asgexport.points``), its points' residual from the rigid template (``points_residual``);
their quantiles at ``i / (K - 1)`` are what
``asgapp.estimator.confidence_of`` (and the C++ client) turn into a confidence in [0, 1]. The
split must be training-domain data (the synthetic validation renders): the tables are a
reference distribution, nothing is fitted to real faces.

The output is written atomically; the input is never replaced unless ``--in-place`` says so.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from asgpose.errors import UserError

#: The metadata key (``asgapp.estimator.CONFIDENCE_KEY``; docs/ARCHITECTURE.md).
CONFIDENCE_KEY = "asgpose.confidence_quantiles"
#: Quantiles per table by default: every percentile.
QUANTILES = 101
#: Significant digits kept per quantile: the tables stay a few kB; both runtimes read the
#: same decimal text, so rounding changes nothing between them.
DIGITS = 6


class ConfidenceError(UserError):
    """A failure of this tool a user can cause (bad model, data, or output path)."""


def measure(model: str | Path, data: str | Path, fmt: str = "csv", threads: int = 0,
            batch: int = 64) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray | None]:
    """``(one_minus_norm (N,), abs_yaw_deg (N,), flip_average, points_residual (N,) | None)``
    of every crop of ``data``, as the runtime computes them for ``model`` by default (the
    residual only for a model with a points head, ``asgexport.points``)."""
    from asgapp.errors import AppError
    from asgapp.estimator import PoseEstimator, postprocess

    from asgpose import crop
    from asgpose.datasets import read_dataset
    from asgpose.datasets.records import load_image

    try:
        est = PoseEstimator(model, threads=threads)
    except AppError as e:
        raise ConfidenceError(e.message) from e
    recs = read_dataset(data, fmt)
    if len(recs) < 2:
        raise ConfidenceError(f"{data}: {len(recs)} records; the tables need at least 2")
    S = est.input_size
    spread, ayaw, resid = [], [], []
    for lo in range(0, len(recs), batch):
        crops = []
        for r in recs[lo:lo + batch]:
            img = load_image(r)
            crops.append(crop.crop(img, crop.box_or_image(r.box, img), S))
        raw, residual = est.infer_scores(np.stack(crops))
        poses = postprocess(np.asarray(raw, np.float64))  # no tables: the mean column norm
        spread.append(1.0 - poses.confidence)
        ayaw.append(np.abs(poses.euler_deg[:, 1]))
        if residual is not None:
            resid.append(residual)
    return (np.concatenate(spread), np.concatenate(ayaw), bool(est.flip_average),
            np.concatenate(resid) if resid else None)


def quantile_table(values: np.ndarray, k: int = QUANTILES) -> list[float]:
    """``k`` quantiles of ``values`` ``(N,)`` at ``i / (k - 1)`` (linear between order
    statistics), rounded to :data:`DIGITS` significant digits; nondecreasing."""
    if k < 2:
        raise ConfidenceError(f"--quantiles must be at least 2, got {k}")
    v = np.asarray(values, np.float64)
    if v.size < 2 or not np.all(np.isfinite(v)):
        raise ConfidenceError("the scores must be at least 2 finite numbers")
    q = np.quantile(v, np.linspace(0.0, 1.0, k))
    rounded = np.array([float(f"{t:.{DIGITS}g}") for t in q])
    # Rounding is monotone; the running maximum only guards the interpolation's last bit.
    return [float(t) for t in np.maximum.accumulate(rounded)]


def tables(one_minus_norm: np.ndarray, abs_yaw: np.ndarray, source: str,
           k: int = QUANTILES, flip_average: bool | None = None,
           points_residual: np.ndarray | None = None) -> dict:
    """The metadata value (as a dict): the tables, where they come from and how many crops."""
    out: dict = {"one_minus_norm": quantile_table(one_minus_norm, k),
                 "abs_yaw": quantile_table(abs_yaw, k),
                 "source": source, "n": int(len(one_minus_norm))}
    if points_residual is not None:
        out["points_residual"] = quantile_table(points_residual, k)
    if flip_average is not None:
        out["flip_average"] = int(flip_average)
    return out


def describe(data: Path, fmt: str) -> str:
    """Where the tables come from, without local paths: the split's folder name and, for
    ``asgpose synth`` output, its engine version, split and seed (its manifest)."""
    try:
        m = json.loads((data / "manifest.json").read_text())
        return (f"asgpose synth VERSION {m.get('version', '?')} split {m.get('split', '?')} "
                f"seed {m.get('seed', '?')} ({data.name})")
    except (OSError, ValueError, AttributeError):
        return f"{data.name} ({fmt})"


def write_tables(model: str | Path, value: dict, out: str | Path,
                 in_place: bool = False) -> Path:
    """``model`` with ``value`` as its ``asgpose.confidence_quantiles`` (replacing any), written
    atomically to ``out``; ``out`` may be ``model`` only with ``in_place``."""
    import onnx
    from asgexport.onnx_meta import save_model_atomic, set_metadata

    src, dst = Path(model), Path(out)
    if dst.exists() and dst.resolve() == src.resolve() and not in_place:
        raise ConfidenceError(f"--out {dst} is the input model: pass --in-place to replace it")
    proto = onnx.load(str(src))
    set_metadata(proto, {CONFIDENCE_KEY: json.dumps(value, separators=(",", ":"))})
    return save_model_atomic(proto, dst)


def add_confidence_tables(model: str | Path, data: str | Path, out: str | Path,
                          fmt: str = "csv", k: int = QUANTILES, threads: int = 0,
                          in_place: bool = False) -> dict:
    """Measure ``model`` on ``data`` and write it with its tables to ``out``; returns the
    tables (the metadata value as a dict)."""
    data = Path(data)
    if not data.exists():
        raise ConfidenceError(f"data not found: {data}")
    spread, ayaw, flip, resid = measure(model, data, fmt, threads)
    value = tables(spread, ayaw, describe(data, fmt), k, flip, resid)
    write_tables(model, value, out, in_place)
    # Read back through the runtime: a table it would refuse must not be written silently.
    from asgapp.errors import AppError
    from asgapp.estimator import PoseEstimator

    try:
        got = PoseEstimator(out, threads=1).confidence_quantiles
    except AppError as e:
        raise ConfidenceError(f"the written file does not load: {e.message}") from e
    if got is None or len(got.one_minus_norm) != k or (
            (got.points_residual is None) != (resid is None)):
        raise ConfidenceError(f"{out}: the tables did not round-trip")
    return value


def summary(value: dict) -> str:
    """One line on the tables: where from, and each table's median and range."""
    n, y = value["one_minus_norm"], value["abs_yaw"]
    text = (f"from {value['n']} crops of {value['source']} (flip_average "
            f"{value.get('flip_average')}): 1 - norm median {n[len(n) // 2]:.4g} "
            f"[{n[0]:.4g}, {n[-1]:.4g}], |yaw| median {y[len(y) // 2]:.4g} "
            f"[{y[0]:.4g}, {y[-1]:.4g}] deg")
    r = value.get("points_residual")
    if r:
        text += f", points residual median {r[len(r) // 2]:.4g} [{r[0]:.4g}, {r[-1]:.4g}]"
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m asgexport.confidence",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("model", type=Path, help="the ONNX pose model")
    ap.add_argument("--data", type=Path, required=True,
                    help="the synthetic validation split (training-domain data)")
    ap.add_argument("--out", type=Path, required=True, help="the ONNX file to write")
    ap.add_argument("--format", default="csv", help="dataset format of --data (default csv)")
    ap.add_argument("--quantiles", type=int, default=QUANTILES,
                    help=f"quantiles per table (default {QUANTILES})")
    ap.add_argument("--threads", type=int, default=0, help="onnxruntime threads (0: its own)")
    ap.add_argument("--in-place", action="store_true",
                    help="allow --out to be the input model (replaced atomically)")
    a = ap.parse_args(argv)
    if not a.model.is_file():
        print(f"error: model not found: {a.model}", file=sys.stderr)
        return 2
    from asgpose.cli_errors import run_tool

    def run() -> None:
        v = add_confidence_tables(a.model, a.data, a.out, a.format, a.quantiles, a.threads,
                                  a.in_place)
        print(f"{a.out}: {CONFIDENCE_KEY} {summary(v)}")

    return run_tool(run, (ValueError, OSError))


if __name__ == "__main__":
    sys.exit(main())
