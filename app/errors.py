"""User-facing failures and their exit codes (``docs/PIPELINE.md``, shared with the C++ client).

Every failure the user can cause ends as one line on stderr and one of these codes; the
CLI turns :class:`AppError` into that, never into a traceback.
"""

from __future__ import annotations

import signal
from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    #: A bug: an exception the runtime did not anticipate (still one line, no traceback).
    INTERNAL = 1
    #: Bad command line (typer/click's own code).
    USAGE = 2
    #: Input missing, unreadable, or not an image/video; camera or stream cannot be opened.
    INPUT_UNREADABLE = 3
    #: The video opens but its frames cannot be decoded (corrupt or truncated).
    INPUT_CORRUPT = 4
    #: A valid container with no frame at all.
    INPUT_EMPTY = 5
    #: A URL scheme the runtime does not read.
    UNSUPPORTED_URL = 6
    #: The pose model file is missing, not ONNX, has the wrong inputs/outputs, or bad
    #: ``asgpose.*`` metadata.
    MODEL_INVALID = 7
    #: No ``--model`` and the packaged default model is missing (a broken installation).
    NO_MODEL = 8
    #: An output path cannot be written (folder missing, permissions, disk full), or it is an
    #: input or another output of the same run (writing it would destroy that file).
    OUTPUT_UNWRITABLE = 9
    #: ``batch``: at least one file failed (the others were processed).
    BATCH_FAILURES = 10
    #: Stopped by SIGINT (Ctrl-C): 128 + 2, the shell convention.
    INTERRUPTED = 130
    #: The reader of stdout went away (``asgapp video V | head``): 128 + 13, what a shell
    #: reports for a tool that SIGPIPE ended. No message, like such a tool.
    BROKEN_PIPE = 141
    #: Stopped by SIGTERM: 128 + 15.
    TERMINATED = 143


class AppError(Exception):
    """A failure with a one-line message and an exit code."""

    def __init__(self, code: ExitCode, message: str) -> None:
        super().__init__(message)
        self.code = ExitCode(code)
        # One line, whatever the underlying library said.
        self.message = " ".join(str(message).split())

    def __str__(self) -> str:
        return self.message


class Interrupted(Exception):
    """Raised in the main thread by the SIGINT/SIGTERM handlers of the CLI."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted by signal {signum}")
        self.signum = signum


class StdoutClosed(Interrupted):
    """stdout's reader closed the pipe (EPIPE): the run stops as on a signal, quietly."""

    def __init__(self) -> None:
        super().__init__(signal.SIGPIPE)


#: One line per exit code, for ``asgapp --help`` (the installed wheel has no docs folder).
EXIT_CODE_HELP = {
    ExitCode.OK: "success",
    ExitCode.INTERNAL: "internal error",
    ExitCode.USAGE: "bad command line or unavailable --provider",
    ExitCode.INPUT_UNREADABLE: "input missing or unreadable",
    ExitCode.INPUT_CORRUPT: "corrupt or truncated video",
    ExitCode.INPUT_EMPTY: "video with zero frames",
    ExitCode.UNSUPPORTED_URL: "unsupported URL scheme",
    ExitCode.MODEL_INVALID: "bad pose model",
    ExitCode.NO_MODEL: "default model not installed",
    ExitCode.OUTPUT_UNWRITABLE: "output not writable, or the same file as an input",
    ExitCode.BATCH_FAILURES: "batch: some files failed",
    ExitCode.INTERRUPTED: "SIGINT (finished frames kept)",
    ExitCode.BROKEN_PIPE: "stdout closed",
    ExitCode.TERMINATED: "SIGTERM (finished frames kept)",
}
