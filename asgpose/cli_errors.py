"""The error contract of the ``asgpose`` commands: one line on stderr and an exit code.

Shared by ``asgpose.cli`` and ``asgpose.synth.cli``; imports only typer, so that
``asgpose --help`` stays quick. ``ASGPOSE_DEBUG=1`` lets the traceback through instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, NoReturn

import typer

#: Exit codes: 2 = bad usage or input (typer/click also use 2 for usage errors).
EXIT_INTERNAL = 1
EXIT_INPUT = 2
EXIT_CHECK_FAILED = 3
EXIT_INTERRUPTED = 130
DEBUG_ENV = "ASGPOSE_DEBUG"


def fail(message: object, code: int = EXIT_INPUT) -> NoReturn:
    """Print ``error: message`` on one line (whitespace collapsed) and exit with ``code``."""
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    raise typer.Exit(code)


def guard(fn: Callable[[], Any], user_errors: tuple[type[BaseException] | str, ...] = (),
          bar: Any = None, interrupted: str = "interrupted") -> Any:
    """Run ``fn`` and turn what escapes it into one line and an exit code.

    - ``user_errors`` (classes, or class names where importing the class would load torch):
      the message, :data:`EXIT_INPUT`;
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
        classes = tuple(c for c in user_errors if not isinstance(c, str))
        if isinstance(e, classes) or type(e).__name__ in user_errors:
            fail(e)
        signum = getattr(e, "signum", None)
        if isinstance(signum, int):
            fail(e, 128 + signum)
        fail(f"{type(e).__name__}: {e}", EXIT_INTERNAL)
