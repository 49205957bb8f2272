"""The error contract of the ``asgpose`` commands: one line on stderr and an exit code.

Shared by ``asgpose.cli`` and ``asgpose.synth.cli`` (and, through :func:`run_tool`, the
argparse tools of ``asgexport``); imports only typer and
:mod:`asgpose.errors`, so that ``asgpose --help`` stays quick. ``ASGPOSE_DEBUG=1`` lets the
traceback through instead.

Exit codes, one table with ``asgapp``'s (``asgapp.errors.ExitCode``): 1 = internal error,
2 = bad usage or input (typer/click also use 2), 11 = a check that ran failed (``asgpose
export --check``), 128 + N = stopped by signal N. asgapp's 3-10 mean specific input and output
failures of the runtime; ``asgpose`` uses none of them, so no code means two things.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, NoReturn

import typer

from asgpose.errors import UserError

EXIT_INTERNAL = 1
EXIT_INPUT = 2
EXIT_CHECK_FAILED = 11
EXIT_INTERRUPTED = 130
DEBUG_ENV = "ASGPOSE_DEBUG"


def fail(message: object, code: int = EXIT_INPUT) -> NoReturn:
    """Print ``error: message`` on one line (whitespace collapsed) and exit with ``code``."""
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    raise typer.Exit(code)


def guard(fn: Callable[[], Any], user_errors: tuple[type[BaseException], ...] = (),
          bar: Any = None, interrupted: str = "interrupted") -> Any:
    """Run ``fn`` and turn what escapes it into one line and an exit code.

    - :class:`~asgpose.errors.UserError` and ``user_errors`` (more classes, e.g. OSError
      kinds): the message, :data:`EXIT_INPUT`;
    - an exception carrying ``signum`` (``asgpose.train.TrainingInterrupted``: the run was
      checkpointed before stopping): the message, ``128 + signum``;
    - Ctrl-C: ``error: <interrupted>``, :data:`EXIT_INTERRUPTED`;
    - anything else: ``Type: message``, :data:`EXIT_INTERNAL`.

    ``bar``: a progress bar to close first, so that the message gets a line of its own.
    """
    if os.environ.get(DEBUG_ENV):
        return fn()
    try:
        return fn()
    except typer.Exit:
        raise
    except (Exception, KeyboardInterrupt) as e:  # the contract is one line, never a traceback
        if bar is not None:
            bar.close()
        if isinstance(e, KeyboardInterrupt):
            fail(interrupted, EXIT_INTERRUPTED)
        if isinstance(e, (UserError, *user_errors)):
            fail(e)
        signum = getattr(e, "signum", None)
        if isinstance(signum, int):
            fail(e, 128 + signum)
        fail(f"{type(e).__name__}: {e}", EXIT_INTERNAL)


def run_tool(fn: Callable[[], Any], user_errors: tuple[type[BaseException], ...] = ()) -> int:
    """:func:`guard` for a plain (argparse) tool's ``main``: ``fn``'s failure as one line on
    stderr, and the exit code returned instead of raised (0 when ``fn`` returns)."""
    try:
        guard(fn, user_errors)
    except typer.Exit as e:
        return int(e.exit_code)
    return 0
