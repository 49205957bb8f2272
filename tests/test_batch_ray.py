"""``asgapp batch --engine ray`` on a real two-node Ray cluster on this machine (issue #18),
the manifest, and the one-line errors without the extras.

The cluster: ``ray start --head`` and a second node joined with ``ray start --address``,
one CPU each, separate temporary folders, a random auth token, all on loopback addresses.
The nodes are 127.0.0.2 and 127.0.0.3, not 127.0.0.1: Ray replaces ``127.0.0.1`` and
``localhost`` by the machine's network address when a node joins (``resolve_ip_for_localhost``),
and the test talks to loopback only. Every process of the cluster inherits a marker variable
from ``ray start``; the finaliser ends exactly those processes, by pid (``ray stop`` would end
every Ray of the machine). Outputs are compared byte for byte with the local engine's.

Skips, with the reason, where the ``[ray]`` extra is not installed; the Parquet cases also
need the ``[parquet]`` extra.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from asgapp import batch
from asgapp.cluster import BatchActor, RayExecutor
from asgapp.errors import AppError, ExitCode
from asgapp.runner import Options

from tests.app_support import REPO, run_cli, write_video
from tests.test_app_cli import assert_one_line_error

RAY_REASON = 'needs the [ray] extra: pip install "asgpose[ray]"'
PARQUET_REASON = 'needs the [parquet] extra: pip install "asgpose[parquet]"'
#: The cluster's processes carry ``MARKER=<token>`` in their environment.
MARKER = "ASGPOSE_TEST_RAY_CLUSTER"
#: A Ray command, a CLI run on the cluster: generous, the machine may be busy.
RAY_TIMEOUT_S = 600
#: The detector size the test runs use: the clips are 320x240.
DET = ["--det-size", "320"]


# ------------------------------------------------------------------ recordings


def _sample_frames() -> list[np.ndarray]:
    """The committed sample clip (two faces), at 320x240."""
    cap = cv2.VideoCapture(str(REPO / "samples" / "synth_clip.mp4"))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.resize(f, (320, 240), interpolation=cv2.INTER_AREA))
    assert len(frames) >= 80, "samples/synth_clip.mp4 is committed: 80 frames"
    return frames


@pytest.fixture(scope="module")
def short_videos(tmp_path_factory) -> Path:
    """Four 20-frame recordings with faces and one broken file (``broken.avi``)."""
    d = tmp_path_factory.mktemp("short")
    frames = _sample_frames()
    for k in range(4):
        write_video(d / f"rec{k}.avi", frames[20 * k:20 * (k + 1)], fps=10.0)
    (d / "broken.avi").write_text("not a video")
    return d


@pytest.fixture(scope="module")
def long_videos(tmp_path_factory) -> Path:
    """Four 240-frame recordings: long enough to be inside one when we kill something."""
    d = tmp_path_factory.mktemp("long")
    frames = _sample_frames()[:80]
    for k in range(4):
        write_video(d / f"rec{k}.avi", (frames[k:] + frames[:k]) * 3, fps=10.0)
    return d


def _batch(in_dir: Path, out_dir: Path, model: Path, *extra: str,
           env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return run_cli("batch", str(in_dir), "--out-dir", str(out_dir), "--model", str(model),
                   "--workers", "2", "--threads", "1", "--manifest", *DET, *extra,
                   timeout=RAY_TIMEOUT_S, env=env)


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def _hidden(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def local_short(short_videos, model, tmp_path_factory) -> dict[str, Path]:
    """The local engine's outputs of ``short_videos``, per format."""
    outs = {}
    for fmt in ("csv", "parquet"):
        if fmt == "parquet" and not _has("pyarrow"):
            continue
        out = tmp_path_factory.mktemp(f"local_{fmt}")
        p = _batch(short_videos, out, model, "--format", fmt)
        assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
        outs[fmt] = out
    return outs


@pytest.fixture(scope="module")
def local_long(long_videos, model, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local_long")
    p = _batch(long_videos, out, model)
    assert p.returncode == 0, p.stderr
    return out


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


# ------------------------------------------------------------------ the cluster


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _marked_pids(token: str, title: str = "") -> list[int]:
    """Processes whose environment has ``MARKER=token...`` (each node's processes have
    ``token:NODE``) and ``title`` in their command line (Ray sets it to
    ``ray::Class.method`` while an actor's method runs)."""
    needle = f"{MARKER}={token}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            environ = Path(f"/proc/{d}/environ").read_bytes()
            cmdline = Path(f"/proc/{d}/cmdline").read_bytes()
        except OSError:
            continue
        if any(v.startswith(needle) for v in environ.split(b"\0")) \
                and title.encode() in cmdline:
            pids.append(int(d))
    return pids


class Cluster:
    """A running two-node test cluster: ``address`` to join, ``env`` the variables a process
    that joins it needs (the auth token, the marker)."""

    def __init__(self, address: str, env: dict[str, str], token: str) -> None:
        self.address = address
        self.env = env
        self.token = token

    def workers(self, title: str = "ray::BatchActor") -> list[int]:
        return _marked_pids(self.token, title)


def _ray(args: list[str], env: dict[str, str], timeout: float = RAY_TIMEOUT_S) -> str:
    exe = Path(sys.executable).with_name("ray")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ray.scripts.scripts"]
    p = subprocess.run(cmd + args, env=dict(os.environ, **env), capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, f"ray {' '.join(args)} failed:\n{p.stdout}\n{p.stderr}"
    return p.stdout + p.stderr


def _start_node(args: Callable[[], list[str]], env: dict[str, str], marker: str,
                attempts: int = 3) -> None:
    """``ray start args()``, again (fresh ports) after ending what a failed try left: Ray
    gives a node 30 s to register, which a loaded machine can miss."""
    for attempt in range(attempts):
        try:
            _ray(args(), dict(env, **{MARKER: marker}))
            return
        except AssertionError:
            if attempt == attempts - 1:
                raise
            _stop(marker, [])


def _stop(token: str, temp_dirs: list[Path]) -> None:
    """End every process of the test cluster (SIGTERM, then SIGKILL), by pid."""
    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        pids = _marked_pids(token)
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while pids and time.monotonic() < deadline and _marked_pids(token):
            time.sleep(0.2)
    for d in temp_dirs:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    pytest.importorskip("ray", reason=RAY_REASON)
    token = secrets.token_hex(16)
    env = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token, "RAY_USAGE_STATS_ENABLED": "0",
           MARKER: token}
    # Short paths: Ray puts unix sockets under its temporary folder (108-byte limit).
    temp_dirs = [Path(tempfile.mkdtemp(prefix="asgray", dir="/tmp")) for _ in range(2)]
    common = ["--num-cpus", "1", "--object-store-memory", str(100 * 2**20),
              "--disable-usage-stats"]
    address = ""

    def head() -> list[str]:
        nonlocal address
        port = _free_port()
        address = f"127.0.0.2:{port}"
        return ["start", "--head", "--node-ip-address", "127.0.0.2", "--port", str(port),
                "--temp-dir", str(temp_dirs[0]), "--include-dashboard", "false",
                "--dashboard-agent-listen-port", str(_free_port()),
                "--ray-client-server-port", str(_free_port()), *common]

    def worker() -> list[str]:
        return ["start", "--address", address, "--node-ip-address", "127.0.0.3",
                "--temp-dir", str(temp_dirs[1]),
                "--dashboard-agent-listen-port", str(_free_port()), *common]

    try:
        _start_node(head, env, f"{token}:head")
        _start_node(worker, env, f"{token}:worker")
        deadline = time.monotonic() + 120
        while True:
            status = _ray(["status", "--address", address], env)
            if status.count(" node_") >= 2:
                break
            assert time.monotonic() < deadline, f"the second node did not join:\n{status}"
            time.sleep(2)
        yield Cluster(address, env, token)
    finally:
        _stop(token, temp_dirs)
        assert _marked_pids(token) == [], "the test cluster outlived its finaliser"


def _ray_batch(cluster: Cluster, in_dir: Path, out_dir: Path, model: Path,
               *extra: str) -> subprocess.CompletedProcess:
    return _batch(in_dir, out_dir, model, "--engine", "ray", "--address", cluster.address,
                  *extra, env=cluster.env)


# ------------------------------------------------------------------ same outputs


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_ray_outputs_equal_the_local_engines(cluster, short_videos, local_short, model,
                                             tmp_path, fmt):
    if fmt == "parquet" and not _has("pyarrow"):
        pytest.skip(PARQUET_REASON)
    out = tmp_path / "out"
    p = _ray_batch(cluster, short_videos, out, model, "--format", fmt)
    # The broken recording fails by name; the four others are done; the exit code says so.
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert "asgapp: broken.avi: " in p.stderr
    assert "5 files: 4 done, 0 skipped (finished before), 1 failed; 80 frames" in p.stderr
    assert "Traceback" not in p.stderr
    expected = _files(local_short[fmt])
    assert sorted(expected) == sorted([f"rec{k}.{fmt}" for k in range(4)]
                                      + [f"_manifest.{fmt}"])
    assert _files(out) == expected  # every table and the manifest, byte for byte
    # A rerun does nothing but report (and rewrites the same manifest).
    p = _ray_batch(cluster, short_videos, out, model, "--format", fmt)
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert "4 skipped" in p.stderr
    assert _files(out) == expected


# ------------------------------------------------------------------ faults


def _wait_for(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.slow
def test_a_killed_worker_is_retried(cluster, long_videos, local_long, model, tmp_path):
    out = tmp_path / "out"
    with open(tmp_path / "stderr.txt", "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "asgapp.cli", "batch", str(long_videos), "--out-dir",
             str(out), "--model", str(model), "--workers", "2", "--threads", "1",
             "--manifest", *DET, "--engine", "ray", "--address", cluster.address],
            stdout=subprocess.DEVNULL, stderr=err, env=dict(os.environ, **cluster.env))
    try:
        # A worker is inside a recording: its temporary table exists, its method runs.
        _wait_for(lambda: out.is_dir() and _hidden(out) and cluster.workers(
            "ray::BatchActor.process"), RAY_TIMEOUT_S, "a worker inside a recording")
        victims = cluster.workers("ray::BatchActor.process")
        in_progress = _hidden(out)
        os.kill(victims[0], signal.SIGKILL)
        rc = proc.wait(timeout=RAY_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = (tmp_path / "stderr.txt").read_text()
    assert rc == 0, stderr
    assert "4 files: 4 done, 0 skipped (finished before), 0 failed; 960 frames" in stderr
    assert in_progress, "the kill landed inside a recording"
    # Nothing lost, nothing duplicated, nothing half-written: the local engine's bytes, and
    # no temporary file left by the killed attempt.
    assert _files(out) == _files(local_long)
    assert _hidden(out) == []


@pytest.mark.slow
def test_a_rerun_after_a_killed_driver_completes_the_set(cluster, long_videos, local_long,
                                                          model, tmp_path):
    out = tmp_path / "out"
    driver = subprocess.Popen(
        [sys.executable, "-m", "asgapp.cli", "batch", str(long_videos), "--out-dir", str(out),
         "--model", str(model), "--workers", "2", "--threads", "1", "--manifest", *DET,
         "--engine", "ray", "--address", cluster.address],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ, **cluster.env))
    try:
        _wait_for(lambda: out.is_dir() and _hidden(out), RAY_TIMEOUT_S,
                  "a worker inside a recording")
    finally:
        driver.kill()
        driver.wait()
    # Ray ends the actors of a dead driver; until then they could still commit whole files.
    _wait_for(lambda: not cluster.workers(), 120, "the dead driver's actors to end")
    expected = _files(local_long)
    partial = _files(out)
    assert "_manifest.csv" not in partial  # written only by a run that ends
    for name, data in partial.items():
        if not name.startswith("."):
            assert data == expected[name], f"{name} was committed unfinished"
    p = _ray_batch(cluster, long_videos, out, model)
    assert p.returncode == 0, p.stderr
    assert f"{len([n for n in partial if not n.startswith('.')])} skipped" in p.stderr
    assert _files(out) == expected  # the manifest too: no output differs from a clean run


# ------------------------------------------------------------------ the scheduler, without Ray


class _FakeRay:
    """The part of Ray's API that ``RayExecutor`` uses, in this process: an actor's calls
    run when the driver waits for them; ``dies`` names the recordings whose worker dies on
    every attempt, ``broken_init`` makes every actor's model load fail."""

    class exceptions:  # noqa: N801 - the shape of ``ray.exceptions``
        class RayError(Exception):
            pass

        class RayActorError(RayError):
            pass

    def __init__(self, dies: frozenset[str] = frozenset(), broken_init: bool = False) -> None:
        self.dies, self.broken_init = dies, broken_init
        self.calls: list[str] = []
        self.killed = 0
        self.options: dict = {}

    def is_initialized(self) -> bool:
        return True  # "joined" already: RayExecutor neither starts nor stops it

    def remote(self, **options):
        self.options = options
        fake = self

        class Handle:
            """The real BatchActor's methods, without its models (``process_file`` is
            :meth:`_FakeRay.process_file` here)."""

            def __init__(self, opts) -> None:
                actor = BatchActor.__new__(BatchActor)
                actor.opts, actor.parts = opts, None
                actor.error = (7, "bad model") if fake.broken_init else None
                self.ready = _Method(actor.ready)
                self.process = _Method(actor.process)

        return lambda cls: type("Remote", (), {"remote": staticmethod(Handle)})

    def process_file(self, job, opts, parts):
        """A recording: the worker dies (``dies``), else it fails naming its path, after
        leaving a temporary file as a killed attempt would."""
        self.calls.append(job.src.name)
        if job.src.name in self.dies:
            raise self.exceptions.RayActorError("The actor died unexpectedly\nmore")
        (job.out.parent / f".{job.out.name}.0123abcd.tmp").write_text("killed")
        return batch.FileResult(job.src.name, 3, f"cannot read {job.src}")

    def wait(self, refs, num_returns=1, timeout=None):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return ref()

    def kill(self, actor, no_restart=True) -> None:
        self.killed += 1


class _Method:
    def __init__(self, fn) -> None:
        self.fn = fn

    def remote(self, *args):
        return lambda: self.fn(*args)


@pytest.fixture
def fake_plan(tmp_path, monkeypatch):
    def make(fake: _FakeRay, names=("a.avi", "b.avi", "c.avi")):
        monkeypatch.setattr("asgapp.cluster.require_ray", lambda: fake)
        monkeypatch.setattr("asgapp.cluster.process_file", fake.process_file)
        monkeypatch.chdir(tmp_path)
        (tmp_path / "in").mkdir()
        (tmp_path / "out").mkdir()
        jobs = [batch.Job(Path("in") / n, Path("out") / f"{Path(n).stem}.csv") for n in names]
        return jobs, Options(model=Path("m.onnx"), threads=2)

    return make


def test_every_recording_is_reported_once_and_a_dead_worker_is_its_failure(fake_plan):
    fake = _FakeRay(dies=frozenset({"b.avi"}))
    jobs, opts = fake_plan(fake)
    seen: list[batch.FileResult] = []
    executor = RayExecutor(actors=2)
    executor(jobs, opts, seen.append)
    assert sorted(r.name for r in seen) == ["a.avi", "b.avi", "c.avi"]
    assert sorted(fake.calls) == ["a.avi", "b.avi", "c.avi"]  # one task per recording
    by_name = {r.name: r for r in seen}
    assert by_name["b.avi"].code == ExitCode.INTERNAL
    assert by_name["b.avi"].message == "its worker died 3 times (The actor died unexpectedly)"
    # The actor saw absolute paths; the message names the path as the user gave it.
    assert by_name["a.avi"].message == "cannot read in/a.avi"
    # Actors: CPUs = threads, bounded retries, restarted without end; all killed at the end.
    assert fake.options == {"num_cpus": 2, "max_restarts": -1, "max_task_retries": 2,
                            "scheduling_strategy": "SPREAD"}
    assert fake.killed == 2
    # The temporary files that killed attempts left are gone.
    assert sorted(p.name for p in executor.swept) == [".a.csv.0123abcd.tmp",
                                                      ".c.csv.0123abcd.tmp"]
    assert list(Path("out").iterdir()) == []


def test_actors_that_cannot_load_the_model_are_one_error(fake_plan):
    jobs, opts = fake_plan(_FakeRay(broken_init=True))
    with pytest.raises(AppError) as e:
        RayExecutor(actors=2)(jobs, opts, lambda r: None)
    assert (e.value.code, e.value.message) == (ExitCode.MODEL_INVALID, "bad model")


# ------------------------------------------------------------------ manifest (local engine)


def test_manifest_rows_are_the_known_answers(short_videos, local_short, model):
    import csv

    import asgapp

    with open(local_short["csv"] / "_manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    sha = hashlib.sha256(model.read_bytes()).hexdigest()
    assert [r["output"] for r in rows] == ["broken.csv"] + [f"rec{k}.csv" for k in range(4)]
    assert [r["status"] for r in rows] == ["failed", "ok", "ok", "ok", "ok"]
    assert rows[0]["code"] == str(int(ExitCode.INPUT_UNREADABLE)) and rows[0]["message"]
    assert [r["frames"] for r in rows] == ["0", "20", "20", "20", "20"]
    for r in rows[1:]:
        # faces = the rows of the table that have a face
        with open(local_short["csv"] / r["output"], newline="") as fh:
            faces = sum(1 for t in csv.DictReader(fh) if t["face_id"])
        assert int(r["faces"]) == faces > 0
    assert {r["model_sha256"] for r in rows} == {sha}
    assert {r["asgpose_version"] for r in rows} == {asgapp.__version__}
    assert [r["path"] for r in rows] == [str((short_videos / n).absolute()) for n in
                                         ("broken.avi", *(f"rec{k}.avi" for k in range(4)))]


def test_a_rerun_writes_the_same_manifest(short_videos, local_short, model, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(local_short["csv"], out)
    (out / "rec2.csv").unlink()
    (out / "_manifest.csv").unlink()
    p = _batch(short_videos, out, model)
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert "1 done, 3 skipped" in p.stderr
    assert _files(out) == _files(local_short["csv"])


def test_a_recording_named_like_the_manifest_is_refused(model, noise_video, tmp_path):
    vids = tmp_path / "in"
    vids.mkdir()
    shutil.copy(noise_video, vids / "_manifest.avi")
    p = _batch(vids, tmp_path / "out", model)
    assert_one_line_error(p, ExitCode.OUTPUT_UNWRITABLE)
    assert "two outputs are the same file" in p.stderr


# ------------------------------------------------------------------ without the extras


@pytest.fixture
def hidden(tmp_path):
    """A PYTHONPATH entry that makes ``import NAME`` fail as if NAME were not installed."""

    def hide(*names: str) -> dict[str, str]:
        d = tmp_path / "hide"
        d.mkdir(exist_ok=True)
        for name in names:
            message = f"No module named {name!r}"
            (d / f"{name}.py").write_text(
                f"raise ModuleNotFoundError({message!r}, name={name!r})\n")
        return {"PYTHONPATH": os.pathsep.join([str(d), str(REPO),
                                               os.environ.get("PYTHONPATH", "")])}

    return hide


def test_the_local_engine_needs_neither_extra(model, short_videos, local_short, hidden,
                                              tmp_path):
    """Ray and pyarrow are imported only by the engine and the format that use them: with both
    absent, the local engine writes the same CSVs and manifest."""
    out = tmp_path / "out"
    p = _batch(short_videos, out, model, env=hidden("ray", "pyarrow"))
    assert p.returncode == ExitCode.BATCH_FAILURES, p.stderr
    assert _files(out) == _files(local_short["csv"])


def test_engine_ray_without_ray_is_one_line(model, short_videos, hidden, tmp_path):
    out = tmp_path / "out"
    p = run_cli("batch", str(short_videos), "--out-dir", str(out), "--model", str(model),
                "--engine", "ray", env=hidden("ray"))
    assert_one_line_error(p, ExitCode.USAGE)
    assert 'pip install "asgpose[ray]"' in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("cmd", ["batch", "video"])
def test_parquet_without_pyarrow_is_one_line(model, short_videos, hidden, tmp_path, cmd):
    out = tmp_path / "out"
    args = (["batch", str(short_videos), "--out-dir", str(out)] if cmd == "batch"
            else ["video", str(short_videos / "rec0.avi"), "--out", str(out)])
    p = run_cli(*args, "--model", str(model), "--format", "parquet", env=hidden("pyarrow"))
    assert_one_line_error(p, ExitCode.USAGE)
    assert 'pip install "asgpose[parquet]"' in p.stderr
    assert not out.exists()


def test_address_without_engine_ray_is_a_usage_error(model, short_videos, tmp_path):
    p = run_cli("batch", str(short_videos), "--out-dir", str(tmp_path / "o"), "--model",
                str(model), "--address", "127.0.0.2:1")
    assert_one_line_error(p, ExitCode.USAGE)
    assert "--address is for --engine ray" in p.stderr
