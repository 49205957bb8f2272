"""Validate a trained checkpoint and, if it passes the gate, make it the shipped default model.

    python scripts/ship_default.py [CHECKPOINT] [--work DIR] [--temperature T]
                                   [--[no-]flip-average] [--recipe CONFIG] [--dry-run]
                                   [--keep CANDIDATE.onnx] [--points-train RENDERS ...]
    python scripts/ship_default.py --onnx FILE.onnx --synth-val DIR [--points-train ...]

``--onnx`` starts from an exported file instead of a checkpoint (step 1 then only sets the
model version and checks the file in OpenCV 4.6 against onnxruntime; its pose outputs are
the file's own). ``--points-train`` adds a face-points head fitted on those renders to the
frozen network (``python -m asgexport.points``), which gives the confidence a third score.

Steps, each printed with its figures:

1. export CHECKPOINT to ONNX (legacy exporter, opset 17) with the metadata the runtime reads
   (input size, colour order, normalisation, lattice size, versions, training-data licence
   CC0-1.0) and the decode settings (``--temperature``: softmax(logits / T); ``--flip-average``:
   the runtimes' default for test-time flip averaging; defaults: the shipped recipe's, see
   docs/EXPERIMENTS.md "Session 7"), and check it against torch in onnxruntime and Debian's
   OpenCV 4.6 DNN;
   the confidence reference: quantile tables of its two uncertainty scores (1 - mean column
   norm, predicted |yaw|) on the synthetic val split, as the runtimes run it by default,
   stored as ``asgpose.confidence_quantiles`` (``python -m asgexport.confidence``; the
   runtimes' ``confidence`` = 1 - the mean of the two percentiles; nothing from real faces);
2. evaluate it, as the runtimes run it by default, on the validation sets only: the synthetic
   val split (MAE, MAEV, yaw bins), ``aflw-yaw-val`` (real AFLW, yaw only, the whole 120 px
   crop) and the 16 pose fixtures (a sanity check, not a benchmark);
3. the gate: if a model is shipped already, the candidate must not be worse on real
   validation (``aflw-yaw-val`` yaw MAE); without ``aflw-yaw-val`` nothing is shipped;
4. copy the ONNX file to ``app/models/asgpose_default.onnx`` (atomically) and write every
   figure, with the commands behind it, to ``docs/validation/default_model.json``.

AFLW2000 and BIWI (the benchmarks) are never evaluated here.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

from asgpose.atomic import atomic_path, write_text_atomic

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ASGPOSE_SHARED", REPO.parent / "shared"))
SHIPPED = REPO / "app" / "models" / "asgpose_default.onnx"
RECORD = REPO / "docs" / "validation" / "default_model.json"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def evaluate(model: Path, data: Path, fmt: str, flip_average: bool | None = None) -> dict:
    """Figures of ``model`` on ``data``; ``flip_average`` None: the file's own default."""
    from asgpose.evaluate import run_eval

    res = run_eval(data, fmt, model, progress=False, threads=2, flip_average=flip_average)
    keep = ("n", "n_missed", "mae", "pitch", "yaw", "roll", "maev", "yaw_median", "bins", "peer")
    return {k: res[k] for k in keep if k in res}


def brief(res: dict) -> str:
    keys = ("n", "mae", "pitch", "yaw", "roll", "maev", "yaw_median")
    return " ".join(f"{k} {res[k]:.2f}" if isinstance(res.get(k), float) else f"{k} {res[k]}"
                    for k in keys if res.get(k) is not None)


def run_val_split(checkpoint: Path, work: Path) -> Path:
    """The synthetic val split the run validated on (its config.json; roots are relative to
    the work folder), so a run is measured on the renders of its own engine version."""
    cfg_path = checkpoint.parent / "config.json"
    try:
        root = Path(json.loads(cfg_path.read_text())["data"]["val"]["root"])
    except (OSError, ValueError, KeyError, TypeError):
        raise SystemExit(f"error: no data.val.root in {cfg_path}: pass --synth-val") from None
    return root if root.is_absolute() else work / root


def evaluate_sets(cand: Path, sets: list[tuple[str, Path, str]]) -> dict[str, dict]:
    """Step 2: the candidate's figures on each ``(name, folder, format)`` present."""
    figures: dict[str, dict] = {}
    for name, data, fmt in sets:
        if not data.exists():
            print(f"{name}: skipped ({data} absent)")
            continue
        figures[name] = evaluate(cand, data, fmt)
        print(f"{name}: {brief(figures[name])}")
    return figures


def gate_and_ship(cand: Path, args, figures: dict, aflw: Path, synth_val: Path,
                  extra: dict) -> int:
    """Steps 3-4 for a validated candidate: keep a copy if asked, the gate against the
    shipped model on real validation, then (unless a dry run) the copy into the repo and the
    record, ``extra`` holding what the candidate came from. -> the exit code."""
    from asgexport.onnx_meta import read_metadata

    if args.keep is not None:
        with atomic_path(args.keep) as tmp:
            shutil.copyfile(cand, tmp)
        print(f"candidate kept at {args.keep}")
    gate = "no model shipped yet"
    before: dict[str, dict] = {}
    if SHIPPED.is_file():
        old = before["aflw_yaw_val"] = evaluate(SHIPPED, aflw, "aflw-yaw")
        if synth_val.exists():
            before["synthetic_val"] = evaluate(SHIPPED, synth_val, "csv")
            print(f"shipped model on synthetic_val: {brief(before['synthetic_val'])}")
        new_yaw, old_yaw = figures["aflw_yaw_val"]["yaw"], old["yaw"]
        print(f"shipped model on aflw_yaw_val: {brief(old)}")
        if new_yaw > old_yaw:
            print(f"not shipped: real yaw MAE {new_yaw:.2f} is worse than the shipped "
                  f"model's {old_yaw:.2f}")
            return 3
        gate = f"aflw_yaw_val yaw MAE {new_yaw:.3f} <= shipped {old_yaw:.3f}"
    print(f"gate: {gate}")
    if args.dry_run:
        print("dry run: nothing shipped")
        return 0
    with atomic_path(SHIPPED) as tmp:
        shutil.copyfile(cand, tmp)
    record = {"model": str(SHIPPED.relative_to(REPO)), "bytes": SHIPPED.stat().st_size,
              "sha256": sha256(SHIPPED), "metadata": read_metadata(SHIPPED), **extra,
              "validation": figures, "previous_model_on_the_same_sets": before,
              "gate": gate,
              "command": " ".join(["python scripts/ship_default.py", *sys.argv[1:]]),
              "date": f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ}"}
    write_text_atomic(RECORD, json.dumps(record, indent=2) + "\n")
    print(f"shipped {SHIPPED} ({record['bytes']:,} bytes, sha256 {record['sha256'][:12]}); "
          f"figures in {RECORD}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    work = Path(os.environ.get("ASGPOSE_WORK", "/work/asgpose-work"))
    ap.add_argument("checkpoint", nargs="?", type=Path,
                    default=work / "runs" / "default_v6" / "best.pt")
    ap.add_argument("--work", type=Path, default=work, help="the training work folder")
    ap.add_argument("--synth-val", type=Path, default=None,
                    help="synthetic val split (default: the run's own, from its config.json)")
    ap.add_argument("--version", default=None,
                    help="model version recorded in the metadata (default: DATE-COMMIT)")
    ap.add_argument("--temperature", type=float, default=0.1,
                    help="decode temperature recorded in the file (1: the paper's expectation)")
    ap.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=True,
                    help="make test-time flip averaging the file's default in the runtimes")
    ap.add_argument("--recipe", default="configs/default_cpu.yaml",
                    help="the recipe (repo path) that trained the checkpoint, for the metadata")
    ap.add_argument("--dry-run", action="store_true", help="validate, but ship nothing")
    ap.add_argument("--keep", type=Path, default=None,
                    help="also write the validated candidate file here (e.g. for a paired "
                         "comparison with scripts/compare_per_image.py), shipped or not")
    ap.add_argument("--onnx", type=Path, default=None,
                    help="start from this exported file instead of a checkpoint (re-ship it "
                         "with a new version and, with --points-train, a points head)")
    ap.add_argument("--points-train", type=Path, nargs="+", default=None,
                    help="render splits to fit a face-points head on, on the frozen network "
                         "(asgexport.points): the confidence's third score")
    args = ap.parse_args()
    if args.onnx is not None:
        return ship_onnx(args)
    if not (REPO / args.recipe).is_file():
        print(f"error: --recipe {args.recipe}: no such file in the repo", file=sys.stderr)
        return 2

    import torch
    from asgexport.onnx_export import export_onnx
    from asgexport.parity import check_onnxruntime, check_opencv

    from asgpose.models import load_checkpoint

    if not args.checkpoint.is_file():
        print(f"error: checkpoint not found: {args.checkpoint}", file=sys.stderr)
        return 2
    aflw = SHARED / "data" / "aflw-yaw-val"
    fixtures = SHARED / "data" / "pose-fixtures" / "aflw2000-16"
    synth_val = args.synth_val or run_val_split(args.checkpoint, args.work)
    if not aflw.is_dir():
        print(f"error: {aflw} is absent: without real validation nothing is shipped",
              file=sys.stderr)
        return 2
    if not synth_val.is_dir():
        print(f"error: {synth_val} is absent: the confidence tables come from the synthetic val "
              "split (pass --synth-val)", file=sys.stderr)
        return 2
    ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    model, _ = load_checkpoint(args.checkpoint)
    version = args.version or f"{datetime.now(UTC):%Y.%m.%d}-{git_commit()}"
    meta = {"asgpose.model_version": version,
            "asgpose.training_data": "MakeHuman CC0 1.0 synthetic renders (asgpose synth)",
            "asgpose.training_recipe": args.recipe,
            "asgpose.checkpoint_epoch": str(ckpt.get("epoch", "?"))}
    tmpdir = Path(tempfile.mkdtemp(prefix="asgship"))
    try:
        cand = export_onnx(model, tmpdir / "candidate.onnx", data_license="CC0-1.0",
                           extra_metadata=meta, temperature=args.temperature,
                           flip_average=args.flip_average)
        ort = check_onnxruntime(model, cand)
        cv = check_opencv(model, cand)
        print(f"exported {cand.stat().st_size:,} bytes; onnxruntime vs torch "
              f"{json.dumps(ort['max_abs'])} {'ok' if ort['ok'] else 'FAILED'}; opencv "
              + (f"skipped ({cv['skipped']})" if "skipped" in cv else
                 f"{cv.get('cv2')} {json.dumps(cv.get('max_abs'))} "
                 f"{'ok' if cv.get('ok') else 'FAILED ' + str(cv.get('error'))}"))
        if not ort["ok"] or not cv.get("ok", "skipped" in cv):
            print("error: the exported model does not match torch", file=sys.stderr)
            return 1
        # Before the evaluation: the figures are those of the very file that ships.
        points = None
        if args.points_train:
            from asgexport.parity import check_opencv_vs_onnxruntime
            from asgexport.points import add_points_head

            staged, cand = cand, tmpdir / "candidate_points.onnx"
            points = add_points_head(staged, args.points_train, synth_val, cand, threads=2)
            print(f"points head: {json.dumps(points)}")
            cvp = check_opencv_vs_onnxruntime(cand, int(model.config["input_size"]))
            if not cvp.get("ok", "skipped" in cvp):
                print(f"error: OpenCV DNN does not match onnxruntime on the points head: {cvp}",
                      file=sys.stderr)
                return 1
        else:
            from asgexport.confidence import add_confidence_tables, summary

            tables = add_confidence_tables(cand, synth_val, cand, threads=2, in_place=True)
            print(f"confidence tables: {summary(tables)}")

        sets = [("aflw_yaw_val", aflw, "aflw-yaw"), ("synthetic_val", synth_val, "csv"),
                ("pose_fixtures_aflw2000_16", fixtures, "aflw2000")]
        figures = evaluate_sets(cand, sets)
        # The other flip setting on real faces and renders (not used by the gate).
        other = "without_flip_average" if args.flip_average else "flip_average"
        for name, data, fmt in sets[:2]:
            if data.exists():
                key = f"{name}_{other}"
                figures[key] = evaluate(cand, data, fmt, flip_average=not args.flip_average)
                print(f"{key}: {brief(figures[key])}")

        return gate_and_ship(cand, args, figures, aflw, synth_val, {
            "checkpoint": {"path": str(args.checkpoint), "epoch": ckpt.get("epoch"),
                           "selected_on": ckpt.get("best")},
            "parity": {"onnxruntime": ort["max_abs"], "opencv": cv.get("max_abs"),
                       "opencv_version": cv.get("cv2")},
            "points_head": points,
            "equivalent_eval_commands": [
                f"asgpose eval --data {d} --format {f}" for _, d, f in sets]})
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def ship_onnx(args) -> int:
    """``--onnx``: the file as the candidate, a points head if asked, the same validation,
    gate and record as a checkpoint's."""
    from asgexport.onnx_meta import read_metadata, save_model_atomic, set_metadata
    from asgexport.parity import check_opencv_vs_onnxruntime

    src = args.onnx
    if not src.is_file():
        print(f"error: model not found: {src}", file=sys.stderr)
        return 2
    aflw = SHARED / "data" / "aflw-yaw-val"
    fixtures = SHARED / "data" / "pose-fixtures" / "aflw2000-16"
    if not aflw.is_dir():
        print(f"error: {aflw} is absent: without real validation nothing is shipped",
              file=sys.stderr)
        return 2
    if args.synth_val is None or not args.synth_val.is_dir():
        print("error: --onnx needs --synth-val DIR (the confidence tables and the template "
              "come from it)", file=sys.stderr)
        return 2
    import onnx

    version = args.version or f"{datetime.now(UTC):%Y.%m.%d}-{git_commit()}"
    tmpdir = Path(tempfile.mkdtemp(prefix="asgship"))
    try:
        proto = onnx.load(str(src))
        set_metadata(proto, {"asgpose.model_version": version})
        cand = save_model_atomic(proto, tmpdir / "candidate.onnx")
        points = None
        if args.points_train:
            from asgexport.points import add_points_head

            staged = cand
            cand = tmpdir / "candidate_points.onnx"
            points = add_points_head(staged, args.points_train, args.synth_val, cand,
                                     threads=2)
            print(f"points head: {json.dumps(points)}")
        else:
            from asgexport.confidence import add_confidence_tables, summary

            tables = add_confidence_tables(cand, args.synth_val, cand, threads=2,
                                           in_place=True)
            print(f"confidence tables: {summary(tables)}")
        size = int(read_metadata(cand)["asgpose.input_size"])
        cv = check_opencv_vs_onnxruntime(cand, size)
        print("opencv vs onnxruntime " + (f"skipped ({cv['skipped']})" if "skipped" in cv else
              f"{cv.get('cv2')} {json.dumps(cv.get('max_abs'))} "
              f"{'ok' if cv.get('ok') else 'FAILED ' + str(cv.get('error'))}"))
        if not cv.get("ok", "skipped" in cv):
            print("error: OpenCV DNN does not match onnxruntime on the file", file=sys.stderr)
            return 1
        figures = evaluate_sets(cand, [
            ("aflw_yaw_val", aflw, "aflw-yaw"), ("synthetic_val", args.synth_val, "csv"),
            ("pose_fixtures_aflw2000_16", fixtures, "aflw2000")])
        return gate_and_ship(cand, args, figures, aflw, args.synth_val, {
            "source_onnx": {"path": str(src), "sha256": sha256(src)},
            "points_head": points,
            "parity": {"opencv_vs_onnxruntime": cv.get("max_abs"),
                       "opencv_version": cv.get("cv2")}})
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
