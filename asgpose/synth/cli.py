"""``asgpose synth`` and ``asgpose synth-video``: typer commands, registered by ``asgpose.cli``.

Importing this module is cheap (no numba, no torch): the renderer loads when a command runs.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated

import typer

from asgpose.cli_errors import fail, guard

ASSETS_ENV = "ASGPOSE_ASSETS"
ASSETS_HELP = f"MakeHuman assets folder (default ${ASSETS_ENV})"
PROCEDURAL_HELP = "procedural test head instead of MakeHuman (smoke tests only, not for training)"
ENGINE_HELP = ("renderer version to reproduce (default: the current one; 4 = MakeHuman's head "
               "axes as the label frame, before the canonical face frame of 5; 5 = heads "
               "without the upper body, clothing and facial variety of 6; 6 = crops framed "
               "by every face point, before 7 framed them by the points facing the camera; "
               "7 = without the headwear and background-matched light of 8; 8 = without "
               "the cast shadows and ambient occlusion of 9; 10 = 9 through distorting "
               "lenses; 11 = 9 with shadows tested per pixel; 12 = 11 with the occluders' "
               "shadows; 10 to 12 are not the default)")
POSE_PRIOR_HELP = ("still-pose prior: wide (every engine version's) | photo (narrower pitch "
                   "and roll) | flat-pitch (wider pitch); the last two are experiments")

WITHOUT_HELP = ("comma-separated features of the engine version to leave out, for ablations: "
                "headwear (no beanies, caps or headphones) | background-light (light not "
                "matched to the background)")


def check_engine_version(version: str | None) -> str:
    """``--engine-version`` (None: the current one), or a one-line error."""
    from asgpose.synth.engine import ENGINE_VERSIONS, VERSION

    if version is None:
        return VERSION
    if version not in ENGINE_VERSIONS:
        fail(f"--engine-version must be one of {', '.join(ENGINE_VERSIONS)}, not {version!r}")
    return version


#: Ctrl-C during rendering: finished shards are on disk and the next run skips them.
_INTERRUPTED = "interrupted (complete shards are kept: run again to resume)"


def resolve_assets(assets: Path | None, procedural: bool) -> str | None:
    """The assets folder (``--assets``, else ``$ASGPOSE_ASSETS``); None with ``--procedural``."""
    if procedural:
        return None
    if assets is None:
        env = os.environ.get(ASSETS_ENV)
        if not env:
            fail(f"no MakeHuman assets: pass --assets DIR or set {ASSETS_ENV}")
        assets = Path(env)
    if not assets.is_dir():
        fail(f"assets folder not found: {assets}")
    try:
        from asgpose.synth.makehuman import load_assets

        load_assets(assets)  # validates here, for a one-line error; each worker loads its own
    except (FileNotFoundError, ValueError) as e:
        fail(f"bad assets folder {assets}: {str(e).splitlines()[0] if str(e) else e}")
    return str(assets)


def parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        fail(f"--size must look like 640x480, not {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (32 <= w <= 4096 and 32 <= h <= 4096):
        fail(f"--size {w}x{h} is out of range (32..4096)")
    return w, h


def synth(
    n: Annotated[int, typer.Option("--n", help="number of images")],
    out: Annotated[Path, typer.Option("--out", help="output folder (shard_XXXXX/, manifest.json)")],
    size: Annotated[int, typer.Option("--size", help="crop size S (S x S JPEG)")] = 128,
    workers: Annotated[int, typer.Option("--workers", help="rendering processes")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="dataset seed")] = 0,
    split: Annotated[str, typer.Option("--split", help="train | val | test (disjoint seeds)")
                     ] = "train",
    assets: Annotated[Path | None, typer.Option("--assets", help=ASSETS_HELP)] = None,
    shard_size: Annotated[int, typer.Option("--shard-size", help="images per shard folder")
                          ] = 1000,
    procedural: Annotated[bool, typer.Option("--procedural", help=PROCEDURAL_HELP)] = False,
    engine_version: Annotated[str | None, typer.Option("--engine-version", help=ENGINE_HELP)
                              ] = None,
    pose_prior: Annotated[str, typer.Option("--pose-prior", help=POSE_PRIOR_HELP)] = "wide",
    without: Annotated[str, typer.Option("--without", help=WITHOUT_HELP)] = "",
) -> None:
    """Render a synthetic training set of labelled face crops (resumable, deterministic)."""
    from asgpose.synth.engine import (
        ABLATIONS,
        SPLIT_TAGS,
        DatasetSpec,
        ManifestMismatch,
        write_dataset,
    )

    if n < 1:
        fail("--n must be >= 1")
    if not 16 <= size <= 1024:
        fail("--size must be in 16..1024")
    if workers < 1:
        fail("--workers must be >= 1")
    if split not in SPLIT_TAGS:
        fail(f"--split must be one of {', '.join(SPLIT_TAGS)}")
    if shard_size < 1:
        fail("--shard-size must be >= 1")
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a folder")
    version = check_engine_version(engine_version)
    from asgpose.synth.poses import POSE_PRIORS

    if pose_prior not in POSE_PRIORS:
        fail(f"--pose-prior must be one of {', '.join(POSE_PRIORS)}, not {pose_prior!r}")
    left_out = tuple(sorted({w.strip() for w in without.split(",") if w.strip()}))
    bad = [w for w in left_out if w not in ABLATIONS]
    if bad:
        fail(f"--without must name some of {', '.join(ABLATIONS)}, not {', '.join(bad)!r}")
    assets_dir = resolve_assets(assets, procedural)
    spec = DatasetSpec(n=n, seed=seed, size=size, split=split, shard_size=shard_size,
                       assets=assets_dir, version=version, pose_prior=pose_prior,
                       without=left_out)
    from tqdm import tqdm

    with tqdm(total=n, unit="img", desc="synth") as bar:
        guard(lambda: write_dataset(out, spec, workers=workers, progress=bar.update),
              (ManifestMismatch, OSError), bar, _INTERRUPTED)
    typer.echo(f"wrote {n} images to {out}")


def synth_video(
    out: Annotated[Path, typer.Option("--out", help="output video (.mp4, mp4v codec)")],
    seconds: Annotated[float, typer.Option("--seconds", help="duration")] = 6.0,
    fps: Annotated[float, typer.Option("--fps", help="frames per second")] = 10.0,
    size: Annotated[str, typer.Option("--size", help="frame size WxH")] = "640x480",
    people: Annotated[int, typer.Option("--people", help="1 or 2")] = 1,
    seed: Annotated[int, typer.Option("--seed", help="clip seed")] = 0,
    assets: Annotated[Path | None, typer.Option("--assets", help=ASSETS_HELP)] = None,
    gt: Annotated[Path | None, typer.Option("--gt", help="ground-truth CSV (default: OUT .csv)")
                  ] = None,
    procedural: Annotated[bool, typer.Option("--procedural", help=PROCEDURAL_HELP)] = False,
    engine_version: Annotated[str | None, typer.Option("--engine-version", help=ENGINE_HELP)
                              ] = None,
) -> None:
    """Render a synthetic video with smooth head motion and its per-frame ground-truth CSV."""
    from asgpose.synth.video import make_video

    wh = parse_size(size)
    if people not in (1, 2):
        fail("--people must be 1 or 2")
    if not 0 < seconds <= 600:
        fail("--seconds must be in (0, 600]")
    if not 1 <= fps <= 120:
        fail("--fps must be in 1..120")
    if out.suffix.lower() != ".mp4":
        fail("--out must end in .mp4")
    version = check_engine_version(engine_version)
    assets_dir = resolve_assets(assets, procedural)
    from tqdm import tqdm

    total = max(int(round(seconds * fps)), 1)
    with tqdm(total=total, unit="frame", desc="synth-video") as bar:
        csv_path = guard(lambda: make_video(out, seconds, fps, wh, people, seed, assets_dir, gt,
                                            progress=bar.update, engine_version=version),
                         (RuntimeError, ValueError, OSError), bar)
    typer.echo(f"wrote {out} and {csv_path}")


def register(app: typer.Typer) -> None:
    """Add ``synth`` and ``synth-video`` to the ``asgpose`` CLI."""
    app.command("synth")(synth)
    app.command("synth-video")(synth_video)


def main() -> None:  # pragma: no cover - manual use without the project CLI
    app = typer.Typer(add_completion=False)
    register(app)
    app()
