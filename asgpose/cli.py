"""The ``asgpose`` command: ``train``, ``eval``, ``export`` (and ``synth``).

Heavy modules (torch, onnx) are imported inside the commands, so ``asgpose --help`` is quick.
A failure the user can cause prints one line ``error: ...`` on stderr and exits non-zero;
set ``ASGPOSE_DEBUG=1`` to see the traceback instead.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from asgpose.cli_errors import EXIT_CHECK_FAILED, fail, guard

app = typer.Typer(no_args_is_help=True, add_completion=False,
                  help="ASG-LDL facial pose estimation: train, evaluate, export.")

#: Exceptions besides asgpose.errors.UserError (ConfigError, EvalError, ExportError) that
#: mean bad user input.
_USER_ERRORS = (FileNotFoundError, NotADirectoryError, PermissionError)
#: What the [train] extra installs (pyproject.toml), by import name.
_TRAIN_EXTRA = {"torch", "torchvision", "onnx", "scipy", "numba", "yaml", "skimage", "tqdm"}


def _with_train_extra_hint(run):
    """``run``, but a module of the [train] extra missing (a runtime-only ``pip install
    asgpose``) says how to get it instead of a bare ModuleNotFoundError."""

    def wrapped():
        try:
            return run()
        except ModuleNotFoundError as e:
            if (e.name or "").split(".")[0] not in _TRAIN_EXTRA:
                raise
            fail(f"this command needs the training extra ({e.name} is not installed): "
                 "pip install 'asgpose[train]'")

    return wrapped


@app.command()
def train(
    config: Annotated[Path | None, typer.Option("--config", "-c", help="YAML/JSON config "
                                                "(see configs/); defaults = the paper's")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="run folder: last.pt, best.pt, "
                                      "metrics.jsonl, config.json")] = Path("runs/asg"),
    resume: Annotated[bool, typer.Option("--resume", help="continue OUT/last.pt exactly")] = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="override KEY=VALUE, e.g. "
                                                   "epochs=3 or model.backbone=tiny")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Train a model (single process, or multi-GPU under torchrun)."""

    def run() -> None:
        from asgpose import config as cfgs
        from asgpose import train as tr

        if resume:
            if config is not None:
                fail("--resume continues the run's own config; drop --config (--set epochs=N "
                     "may extend it)")
            state = tr.train({}, out, resume=True, progress=progress,
                             resume_overrides=set_ or [])
        else:
            cfg = cfgs.apply_overrides(cfgs.load_config(config), set_ or [])
            state = tr.train(cfg, out, progress=progress)
        if os.environ.get("RANK", "0") == "0":
            best = state.get("best")
            msg = f"done: {state['epoch']} epochs, {state['global_step']} steps -> {out}/last.pt"
            if best:
                msg += f"; best {best['metric']} {best['value']:.3f} (epoch {best['epoch']})"
            typer.echo(msg)

    guard(_with_train_extra_hint(run), _USER_ERRORS)


@app.command("eval")
def eval_(
    data: Annotated[Path, typer.Option("--data", "-d", help="dataset folder or file")],
    format: Annotated[str, typer.Option("--format", "-f", help="aflw2000 | biwi | biwi-npz | "
                                        "300wlp | csv | aflw-yaw | opal23")],
    model: Annotated[Path | None, typer.Option("--model", "-m", help="checkpoint (.pt) or "
                                               "exported .onnx; default: the shipped model")]
    = None,
    crop: Annotated[str, typer.Option(help="landmarks (the protocol box) | detector (YuNet)")]
    = "landmarks",
    json_out: Annotated[Path | None, typer.Option("--json", help="write the figures here")]
    = None,
    per_image: Annotated[Path | None, typer.Option("--per-image", help="per-image CSV")] = None,
    size: Annotated[int | None, typer.Option(help="input size (default: the model's)")] = None,
    batch_size: Annotated[int, typer.Option(help="images per forward pass")] = 32,
    threads: Annotated[int, typer.Option(help="CPU threads (0: library default)")] = 0,
    flip_average: Annotated[bool | None, typer.Option(
        "--flip-average/--no-flip-average", help="average each image's pose with its "
        "mirror's, as asgapp --flip-average does (default: the ONNX file's "
        "asgpose.flip_average; off for checkpoints)", show_default=False)] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Evaluate a checkpoint or an ONNX model on a labelled dataset."""

    def run() -> None:
        from asgpose.evaluate import run_eval

        res = run_eval(data, format, model, crop, json_out, per_image, size, batch_size,
                       progress, threads, flip_average)
        keys = ("n", "mae", "pitch", "yaw", "roll", "maev", "yaw_median")
        typer.echo(json.dumps({k: (round(res[k], 3) if isinstance(res.get(k), float)
                                   else res.get(k)) for k in keys}))

    guard(_with_train_extra_hint(run), _USER_ERRORS)


@app.command()
def export(
    checkpoint: Annotated[Path, typer.Argument(help="training checkpoint (.pt)")],
    out: Annotated[Path, typer.Option("--out", "-o", help="ONNX file to write")]
    = Path("model.onnx"),
    opset: Annotated[int, typer.Option(help="ONNX opset (legacy exporter)")] = 17,
    probs: Annotated[bool, typer.Option("--probs", help="also output the lattice "
                                        "distributions 'probs' (B,3,M)")] = False,
    data_license: Annotated[str, typer.Option(help="licence of the training data, recorded "
                                              "in the metadata")] = "unknown",
    temperature: Annotated[float, typer.Option(help="decode temperature: softmax(logits / T) "
                                               "(1 = the paper's expectation)")] = 1.0,
    flip_average: Annotated[bool, typer.Option(
        "--flip-average/--no-flip-average",
        help="record test-time flip averaging as the file's default for the runtimes")]
    = False,
    int8: Annotated[bool, typer.Option("--int8", help="also write OUT with .int8.onnx: static "
                                       "int8 for onnxruntime (needs --calib)")] = False,
    calib: Annotated[Path | None, typer.Option(help="calibration images (folder of crops or "
                                               "a csv dataset folder)")] = None,
    check: Annotated[bool, typer.Option("--check", help="compare with torch: onnxruntime and "
                                        "Debian OpenCV DNN (/usr/bin/python3), <= 1e-4")]
    = False,
) -> None:
    """Export a checkpoint to ONNX (input 'input'; outputs 'matrix', 'asg' [, 'probs'])."""

    def run() -> None:
        from asgexport.onnx_export import _load_model, export_onnx

        if int8 and calib is None:
            fail("--int8 needs --calib DIR")
        if calib is not None and not calib.is_dir():
            fail(f"calibration folder not found: {calib}")
        model = _load_model(checkpoint)
        path = export_onnx(model, out, opset=opset, with_probs=probs, data_license=data_license,
                           temperature=temperature, flip_average=flip_average)
        typer.echo(f"wrote {path}")
        failed = False
        if check:
            from asgexport.parity import check_onnxruntime, check_opencv

            ort = check_onnxruntime(model, path)
            typer.echo("onnxruntime vs torch: " + json.dumps(ort["max_abs"])
                       + (" ok" if ort["ok"] else " FAILED"))
            cv = check_opencv(model, path)
            if "skipped" in cv:
                typer.echo(f"opencv: skipped ({cv['skipped']})")
            elif "error" in cv:
                typer.echo(f"opencv {cv['cv2']}: FAILED: {cv['error']}")
            else:
                typer.echo(f"opencv {cv['cv2']} vs torch (batch 1, 2): "
                           + json.dumps(cv["max_abs"]) + (" ok" if cv["ok"] else " FAILED"))
            failed = not ort["ok"] or not cv.get("ok", True)
        if int8:
            from asgexport.parity import max_abs_diff, ort_outputs, sample_inputs
            from asgexport.quantize import calibration_inputs, quantize_int8

            x = calibration_inputs(calib, int(model.config["input_size"]))
            q = quantize_int8(path, out.with_suffix(".int8.onnx"), x)
            xs = sample_inputs(int(model.config["input_size"]), (2,))[0]
            d = max_abs_diff(ort_outputs(path, xs), ort_outputs(q, xs))
            typer.echo(f"wrote {q} (int8; max |matrix - float| = {d.get('matrix', 0):.4f})")
        if failed:
            raise typer.Exit(EXIT_CHECK_FAILED)

    guard(_with_train_extra_hint(run), _USER_ERRORS)


def _add_synth_commands() -> None:
    """``synth`` and ``synth-video`` live in ``asgpose/synth/cli.py`` (cheap to import)."""
    from asgpose.synth.cli import register

    register(app)


_add_synth_commands()


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover - python -m asgpose.cli / torchrun
    sys.exit(main())
