"""Real-time speed (issue #16): whole processes, start-up included, on one video.

    python scripts/bench_realtime.py [VIDEO] [--rounds 3]
        [--mediapipe-python /work/mpvenv/bin/python] [--canonical OBJ] [--cpp PATH]
        [--python PATH] [--max-faces 1] [--tools asgapp,cpp,mediapipe]
        [--asgapp-args "--det-size 320"] [--cpp-args "--det-size 320"] [--mediapipe-args "..."]

Runs, as separate processes, once untimed (a warm-up: bytecode caches, page cache) and then
once per round, interleaved (the first tool rotates from round to round, so a change in the
machine's load hits each alike), with Python's bytecode cache allowed (``tool_env``):

- ``asgapp``: ``PYTHON -m asgapp.cli video VIDEO --out TMP.csv --max-faces K`` (the Python
  runtime, default model);
- ``asgpose-cli``: the C++ client, ``asgpose-cli video VIDEO --out TMP.csv --max-faces K``
  (``cpp/build/asgpose-cli`` or ``--cpp``; ``scripts/build_cpp.sh`` builds it);
- ``mediapipe``: ``scripts/peer_mediapipe_video.py`` (FaceMesh in video mode plus a fit of
  the canonical face model per face) under ``--mediapipe-python`` (default: this
  interpreter), when that interpreter imports ``mediapipe`` and ``--canonical`` exists.

A tool that cannot run here (no build, no mediapipe, no canonical model) is skipped with the
reason; one that fails stops the benchmark. Each run's FPS = its frames / the process's wall
time (start-up, model loading and decoding included): the frames are the CSV's (asgapp,
asgpose-cli) or the peer's count. Printed: the CPU model, a table per tool (the FPS of each
round and the median) and the issue's ratios from the medians of this run: asgapp / MediaPipe
and asgpose-cli / asgapp. Extra arguments (``--asgapp-args`` etc.) go to each tool as they
are (shell words): compare like with like (``--det-size``, ``--threads``, ``--every``, ...).

The default video is ``../shared/data/videos/py-feat/WolfgangLanger_Pexels.mp4`` (the data
pack, not part of the project). Timings are wall clock: run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("ASGPOSE_SHARED", REPO.parent / "shared"))
DEFAULT_VIDEO = SHARED / "data" / "videos" / "py-feat" / "WolfgangLanger_Pexels.mp4"
DEFAULT_CANONICAL = SHARED / "peers" / "mediapipe" / "canonical_face_model.obj"
DEFAULT_CPP = REPO / "cpp" / "build" / "asgpose-cli"
PEER_SCRIPT = REPO / "scripts" / "peer_mediapipe_video.py"

#: Tool names, in their order in a round (before the rotation) and in the report.
TOOLS = ("asgapp", "asgpose-cli", "mediapipe")
#: ``--tools`` accepts these short names too.
ALIASES = {"cpp": "asgpose-cli", "mp": "mediapipe", "python": "asgapp"}


def parse_tools(text: str) -> tuple[str, ...]:
    """``asgapp,cpp,mediapipe`` -> the tool names, in :data:`TOOLS` order."""
    names = set()
    for item in filter(None, (t.strip() for t in text.split(","))):
        name = ALIASES.get(item, item)
        if name not in TOOLS:
            raise argparse.ArgumentTypeError(
                f"unknown tool {item!r} (asgapp, asgpose-cli or cpp, mediapipe)")
        names.add(name)
    if not names:
        raise argparse.ArgumentTypeError("no tool named")
    return tuple(t for t in TOOLS if t in names)


def positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, not {v}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description="asgapp, asgpose-cli and MediaPipe FaceMesh as whole processes on one video",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("video", nargs="?", type=Path, default=None,
                    help=f"the video (default: {DEFAULT_VIDEO})")
    ap.add_argument("--rounds", type=positive_int, default=3,
                    help="rounds over the tools, interleaved (default 3)")
    ap.add_argument("--tools", type=parse_tools, default=TOOLS,
                    help="comma-separated subset: asgapp, cpp (asgpose-cli), mediapipe")
    ap.add_argument("--max-faces", type=positive_int, default=1,
                    help="faces per frame, for all three (FaceMesh's max_num_faces; default 1)")
    ap.add_argument("--python", type=Path, default=Path(sys.executable),
                    help="the interpreter that runs asgapp (default: this one)")
    ap.add_argument("--cpp", type=Path, default=DEFAULT_CPP,
                    help=f"the asgpose-cli binary (default: {DEFAULT_CPP.relative_to(REPO)})")
    ap.add_argument("--mediapipe-python", type=Path, default=Path(sys.executable),
                    help="an interpreter that imports mediapipe (default: this one)")
    ap.add_argument("--canonical", type=Path, default=DEFAULT_CANONICAL,
                    help="MediaPipe's canonical_face_model.obj (default: the data pack's)")
    ap.add_argument("--asgapp-args", type=shlex.split, default=[],
                    help='extra arguments for asgapp video, e.g. "--det-size 320"')
    ap.add_argument("--cpp-args", type=shlex.split, default=[],
                    help="extra arguments for asgpose-cli video")
    ap.add_argument("--mediapipe-args", type=shlex.split, default=[],
                    help="extra arguments for scripts/peer_mediapipe_video.py")
    return ap


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    if args.video is None:
        args.video = DEFAULT_VIDEO
    return args


def commands(args: argparse.Namespace, out_csv: Path) -> dict[str, list[str]]:
    """The command line of each tool in ``args.tools`` (all write ``out_csv`` or nothing)."""
    video, k = str(args.video), str(args.max_faces)
    cmds = {
        "asgapp": [str(args.python), "-m", "asgapp.cli", "video", video, "--out", str(out_csv),
                   "--max-faces", k, "--quiet", "--no-progress", *args.asgapp_args],
        "asgpose-cli": [str(args.cpp), "video", video, "--out", str(out_csv), "--max-faces", k,
                        "--quiet", *args.cpp_args],
        "mediapipe": [str(args.mediapipe_python), str(PEER_SCRIPT), video, "--canonical",
                      str(args.canonical), "--max-faces", k, *args.mediapipe_args],
    }
    return {t: cmds[t] for t in args.tools}


def why_not(tool: str, args: argparse.Namespace) -> str | None:
    """Why ``tool`` cannot run here (None: it can)."""
    if tool == "asgapp":
        try:
            r = subprocess.run([str(args.python), "-c", "import asgapp.cli"],
                               capture_output=True, text=True, timeout=120, cwd=REPO)
        except OSError as e:
            return f"cannot run {args.python}: {e}"
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["?"])[-1]
            return f"{args.python} cannot import asgapp ({last}); pass --python PATH"
    if tool == "asgpose-cli" and not (args.cpp.is_file() and os.access(args.cpp, os.X_OK)):
        return f"no C++ build at {args.cpp} (scripts/build_cpp.sh, or --cpp PATH)"
    if tool == "mediapipe":
        if not args.canonical.is_file():
            return (f"the canonical face model is absent: {args.canonical} (--canonical PATH; "
                    "the data pack's peers/mediapipe/canonical_face_model.obj)")
        try:
            r = subprocess.run([str(args.mediapipe_python), "-c", "import mediapipe, cv2"],
                               capture_output=True, text=True, timeout=120)
        except OSError as e:
            return f"cannot run {args.mediapipe_python}: {e}"
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["?"])[-1]
            return (f"{args.mediapipe_python} cannot import mediapipe and cv2 ({last}); "
                    "pass --mediapipe-python PATH (e.g. a venv with mediapipe==0.10.14)")
    return None


def csv_frames(path: Path) -> int:
    """The number of distinct frames in a poses CSV (a frame without faces is one row)."""
    with open(path, newline="") as fh:
        return len({row["frame"] for row in csv.DictReader(fh)})


def peer_frames(stdout: str) -> int:
    """The frame count in the peer's JSON line (its last line on stdout)."""
    lines = [ln for ln in stdout.strip().splitlines() if ln.startswith("{")]
    if not lines:
        raise ValueError("the MediaPipe peer printed no result line")
    return int(json.loads(lines[-1])["frames"])


def fps(frames: int, wall_s: float) -> float:
    return frames / wall_s if wall_s > 0 else float("nan")


def ratios(medians: dict[str, float]) -> dict[str, float | None]:
    """The issue's ratios from the median FPS of each tool (None: a tool did not run)."""

    def ratio(a: str, b: str) -> float | None:
        if a in medians and b in medians and medians[b] > 0:
            return medians[a] / medians[b]
        return None

    return {"asgapp / MediaPipe": ratio("asgapp", "mediapipe"),
            "asgpose-cli / asgapp": ratio("asgpose-cli", "asgapp")}


def round_order(tools: tuple[str, ...] | list[str], k: int) -> list[str]:
    """Round ``k``'s order: the tools rotated by ``k``."""
    tools = list(tools)
    if not tools:
        return []
    k %= len(tools)
    return tools[k:] + tools[:k]


def cpu_model(lscpu_text: str) -> str:
    """The ``Model name:`` of ``lscpu``'s output ('unknown' when absent)."""
    for line in lscpu_text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == "Model name":
            return value.strip()
    return "unknown"


def machine_line() -> str:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=30).stdout
    except OSError:
        text = ""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (f"CPU: {cpu_model(text)}; {cpus} of {os.cpu_count()} CPUs; "
            f"load average {os.getloadavg()[0]:.2f}")


@dataclass
class Runs:
    frames: list[int] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)

    @property
    def fps(self) -> list[float]:
        return [fps(n, w) for n, w in zip(self.frames, self.wall_s, strict=True)]

    @property
    def median_fps(self) -> float:
        return statistics.median(self.fps)


def tool_env() -> dict[str, str]:
    """The tools' environment: this one, with Python's bytecode cache allowed. A user's
    Python writes ``.pyc`` files on the first run and reads them afterwards; an environment
    that forbids them (``PYTHONDONTWRITEBYTECODE``, as some sandboxes set) would make every
    Python tool compile its modules on every start, which is not what users see."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def run_once(tool: str, cmd: list[str], out_csv: Path) -> tuple[int, float]:
    """Run one process; -> (frames, wall seconds). Exits with its message when it fails."""
    out_csv.unlink(missing_ok=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=tool_env())
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-8:])
        raise SystemExit(f"bench_realtime: {tool} failed (exit {r.returncode}): "
                         f"{shlex.join(cmd)}\n{tail}")
    frames = peer_frames(r.stdout) if tool == "mediapipe" else csv_frames(out_csv)
    return frames, wall


def report(runs: dict[str, Runs], rounds: int) -> str:
    head = f"{'tool':12s} " + " ".join(f"{'r' + str(k + 1):>7s}" for k in range(rounds))
    lines = [head + f" {'median':>7s}  frames   (FPS = frames / process wall time)"]
    for tool, r in runs.items():
        cells = " ".join(f"{v:7.2f}" for v in r.fps)
        frames = sorted(set(r.frames))
        lines.append(f"{tool:12s} {cells} {r.median_fps:7.2f}  "
                     f"{'/'.join(str(n) for n in frames)}")
    for name, v in ratios({t: r.median_fps for t, r in runs.items()}).items():
        lines.append(f"{name}: " + (f"{v:.2f}x" if v is not None else "n/a (a tool did not run)"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.video.is_file():
        raise SystemExit(f"bench_realtime: video not found: {args.video} (pass VIDEO; the "
                         "default is the data pack's py-feat/WolfgangLanger_Pexels.mp4)")
    tools = []
    for t in args.tools:
        reason = why_not(t, args)
        if reason:
            print(f"skipping {t}: {reason}")
        else:
            tools.append(t)
    if not tools:
        raise SystemExit("bench_realtime: no tool can run")
    print(machine_line())
    print(f"video {args.video}; {args.rounds} rounds, interleaved; max faces {args.max_faces}")
    with tempfile.TemporaryDirectory(prefix="bench_realtime_") as tmp:
        out_csv = Path(tmp) / "poses.csv"
        cmds = commands(args, out_csv)
        for t in tools:
            print(f"  {t}: {shlex.join(cmds[t])}")
        runs = {t: Runs() for t in tools}
        # One untimed run each first: bytecode caches written, the video and the models in
        # the page cache, as on any run after a user's first.
        for t in tools:
            run_once(t, cmds[t], out_csv)
        print("  warm-up: one untimed run of each tool", flush=True)
        for k in range(args.rounds):
            for t in round_order(tools, k):
                frames, wall = run_once(t, cmds[t], out_csv)
                runs[t].frames.append(frames)
                runs[t].wall_s.append(wall)
                print(f"  round {k + 1}: {t} {frames} frames in {wall:.2f} s", flush=True)
    print(report(runs, args.rounds))
    counts = {t: set(r.frames) for t, r in runs.items()}
    if len(set().union(*counts.values())) > 1:
        print("note: the tools decoded different frame counts "
              + ", ".join(f"{t} {sorted(c)}" for t, c in counts.items())
              + " (FPS uses each tool's own count)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
