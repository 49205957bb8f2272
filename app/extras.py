"""The runtime's optional extras (``pip install "asgpose[NAME]"``): import one when a command
asks for what it provides, or stop with one line that says how to install it.

Imported lazily by design: ``asgapp`` without the extras runs everything else.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import AppError, ExitCode


def install_hint(extra: str) -> str:
    return f'pip install "asgpose[{extra}]"'


def require(modules: tuple[str, ...], extra: str, need: str) -> ModuleType:
    """Import ``modules`` in order and return the first; AppError USAGE (one line) naming what
    is missing, who needs it (``need``, e.g. "--engine ray needs Ray") and the install command
    when the extra is not installed."""
    try:
        loaded = [importlib.import_module(m) for m in modules]
    except ImportError as e:
        raise AppError(ExitCode.USAGE, f"{need} ({e.name or e} is not installed): "
                                       f"{install_hint(extra)}") from e
    return loaded[0]
