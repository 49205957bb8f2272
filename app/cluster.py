"""``asgapp batch --engine ray``: the batch's recordings as tasks for a pool of Ray actors.

Each actor (:class:`BatchActor`) loads the detector and the pose model once and processes
one recording per call with the local engine's own code (``asgapp.batch.process_file``), so
each table is committed atomically by the worker that made it, on the shared filesystem
every node sees. The driver (:class:`RayExecutor`, the ``asgapp batch`` process) hands each
free actor the next recording and reports each result as it ends; ``asgapp.batch.run``
around it plans, skips finished files, sums up and writes the manifest, as for the local
engine.

Faults: an actor whose process dies (killed, out of memory, its node lost) is restarted by
Ray, which reloads the models and runs the recording in progress again, at most
``retries`` times more for that recording; then the recording fails (exit code 1 for it,
the run's 10) and the others go on. A killed attempt leaves a hidden temporary file, never
a finished table; the driver deletes this batch's temporary files once every task has
ended. A killed driver takes its actors with it (Ray ends the actors of a dead owner); a
rerun does what is missing.

Ray is imported only here and only when the engine runs: ``ray`` is the ``[ray]`` extra.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import extras
from .batch import FileResult, Job, process_file, remove_temporaries
from .errors import AppError, ExitCode
from .runner import Options, build_parts

#: Runs of a recording after the first when its worker process dies (bounded: a recording
#: that kills its worker every time fails after 1 + RETRIES attempts).
RETRIES = 2
#: Seconds the driver waits, after killing its actors on an interruption, for Ray to report
#: them dead before it deletes their temporary files.
KILL_WAIT_S = 10.0


def require_ray() -> Any:
    """The ``ray`` module; USAGE (one line) when the ``[ray]`` extra is not installed."""
    return extras.require(("ray",), "ray", "--engine ray needs Ray")


class BatchActor:
    """One Ray actor: the models of ``opts``, loaded once, and the recordings it is given.

    Made a Ray actor class by ``ray.remote`` at run time (Ray is not imported with this
    module). A failure to load the models is kept, not raised, so that the driver can report
    it in one line (:meth:`ready`).
    """

    def __init__(self, opts: Options) -> None:
        self.opts = opts
        self.parts = None
        self.error: tuple[int, str] | None = None
        try:
            self.parts = build_parts(opts)
        except AppError as e:
            self.error = (int(e.code), e.message)

    def ready(self) -> tuple[int, str] | None:
        """None once the models are loaded, else the load's (exit code, message)."""
        return self.error

    def process(self, job: Job, shown: Job | None = None) -> FileResult:
        """One recording -> its table (``asgapp.batch.process_file``). ``shown``: the same
        job with the paths as the user gave them (``job``'s are absolute, for any node's
        working folder); a failure's message names those, as the local engine's does."""
        r = process_file(job, self.opts, self.parts)
        if shown is not None and r.message:
            r.message = r.message.replace(str(job.src), str(shown.src)).replace(
                str(job.out), str(shown.out))
        return r


class RayExecutor:
    """An ``asgapp.batch.Executor`` on Ray: ``actors`` actors of ``opts.threads`` CPUs each
    (spread over the nodes), one recording at a time each.

    ``address``: a running cluster (``ray.init(address=...)``: ``HOST:PORT``, ``auto``,
    ``ray://...``); None starts a local Ray with the CPUs the actors ask for, at least this
    machine's. A Ray session this process already has is used as it is.
    """

    #: onnxruntime threads per model per actor when ``--threads`` is 0 (each actor reserves
    #: that many of its node's CPUs).
    default_threads = 1

    def __init__(self, address: str | None = None, actors: int = 1,
                 retries: int = RETRIES) -> None:
        self.address = address
        self.actors = max(1, actors)
        self.retries = retries
        #: Temporary files this run deleted at its end (``asgapp.batch.remove_temporaries``).
        self.swept: list[Path] = []

    def __call__(self, todo: list[Job], opts: Options,
                 tally: Callable[[FileResult], None]) -> None:
        ray = require_ray()
        # The workers' working folder is not this one: paths every node sees are absolute.
        queue = deque((dataclasses.replace(j, src=j.src.absolute(), out=j.out.absolute()), j)
                      for j in todo)
        opts = dataclasses.replace(opts, model=opts.model.absolute())
        owned = self._connect(ray, opts)
        actors: list[Any] = []
        running: dict[Any, tuple[Job, Any]] = {}
        try:
            # Restarts without end, retries per recording bounded: a recording that kills its
            # worker every time fails, and the restarted actor goes on with the others.
            remote = ray.remote(num_cpus=opts.threads, max_restarts=-1,
                                max_task_retries=self.retries,
                                scheduling_strategy="SPREAD")(BatchActor)
            actors = [remote.remote(opts) for _ in range(min(self.actors, len(todo)))]
            self._dispatch(ray, actors, queue, running, tally)
        finally:
            self._stop(ray, actors, running)
            self.swept = remove_temporaries(todo)
            if owned:
                ray.shutdown()

    def _connect(self, ray: Any, opts: Options) -> bool:
        """Join ``address`` or start a local Ray; whether this call started the session."""
        if ray.is_initialized():
            return False
        # ray.init installs its own SIGTERM handler (sys.exit): the command's handlers turn
        # SIGINT/SIGTERM into Interrupted, which ends the run with its documented exit code.
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        kwargs: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False}
        if self.address is None:
            # Enough CPUs for every actor to start (an actor that cannot be placed would
            # wait forever), as the local engine runs as many workers as asked.
            kwargs |= {"num_cpus": max(os.cpu_count() or 1, self.actors * opts.threads),
                       "include_dashboard": False}
        else:
            kwargs["address"] = self.address
        try:
            ray.init(**kwargs)
        except Exception as e:  # noqa: BLE001 - Ray's many connection errors: one line
            where = self.address or "a local Ray"
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise AppError(ExitCode.USAGE, f"cannot start or join {where}: {first}") from e
        finally:
            for s, h in handlers.items():
                if h is not None:
                    signal.signal(s, h)
        return True

    def _dispatch(self, ray: Any, actors: list[Any], queue: deque[tuple[Job, Job]],
                  running: dict[Any, tuple[Job, Any]],
                  tally: Callable[[FileResult], None]) -> None:
        """Give each actor that has loaded its models the next recording of ``queue``
        ((absolute job, job as given) pairs), until all are reported. Actors that Ray cannot
        place yet just never get one."""
        starting = {a.ready.remote(): a for a in actors}
        idle: list[Any] = []
        errors: list[tuple[int, str]] = []
        while queue or running:
            while idle and queue:
                actor = idle.pop()
                job, shown = queue.popleft()
                running[actor.process.remote(job, shown)] = (shown, actor)
            if not running and not starting:
                # Every actor failed to load the models: one error for the run, as the local
                # engine's check of the model gives.
                code, message = errors[0] if errors else (int(ExitCode.INTERNAL),
                                                          "no Ray actor started")
                raise AppError(ExitCode(code), message)
            done, _ = ray.wait([*starting, *running], num_returns=1)
            ref = done[0]
            if ref in starting:
                actor = starting.pop(ref)
                error = self._ready(ray, ref)
                if error is None:
                    idle.append(actor)
                else:
                    errors.append(error)
                continue
            job, actor = running.pop(ref)
            tally(self._result(ray, ref, job))
            idle.append(actor)

    def _ready(self, ray: Any, ref: Any) -> tuple[int, str] | None:
        try:
            return ray.get(ref)
        except ray.exceptions.RayError as e:
            return int(ExitCode.INTERNAL), f"a Ray actor did not start: {_first_line(e)}"

    def _result(self, ray: Any, ref: Any, job: Job) -> FileResult:
        """The recording's FileResult; a worker that died on every attempt is its failure."""
        try:
            return ray.get(ref)
        except ray.exceptions.RayActorError as e:
            return FileResult(job.src.name, int(ExitCode.INTERNAL),
                              f"its worker died {1 + self.retries} times "
                              f"({_first_line(e)})")
        except ray.exceptions.RayError as e:
            return FileResult(job.src.name, int(ExitCode.INTERNAL), _first_line(e))

    def _stop(self, ray: Any, actors: list[Any], running: dict[Any, tuple[Job, Any]]) -> None:
        """Kill the actors (no restart); after an interruption, wait until Ray reports the
        recordings in progress ended, so that their temporary files can go."""
        for actor in actors:
            try:
                ray.kill(actor, no_restart=True)
            except Exception:  # noqa: BLE001, S110 - an actor already gone is fine
                pass
        if running:
            try:
                ray.wait(list(running), num_returns=len(running), timeout=KILL_WAIT_S)
            except Exception:  # noqa: BLE001, S110 - best effort on the way out
                pass


def _first_line(e: BaseException) -> str:
    """A Ray error as one line: its first non-empty line (Ray's messages span many)."""
    for line in str(e).splitlines():
        if line.strip():
            return " ".join(line.split())
    return type(e).__name__
