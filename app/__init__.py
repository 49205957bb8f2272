"""asgapp: the torch-free streaming runtime for asgpose models, and its Python API.

    import asgapp
    faces = asgapp.estimate("photo.jpg")
    with asgapp.open_video("clip.mp4") as video:
        for frame in video:
            ...

The API (``asgapp.api``) loads on first use, so that ``import asgapp.errors`` and the
command's start stay light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .api import Face, HeadPose, PoseFrame, Tracker, Video, estimate, open_video
    from .errors import AppError, ExitCode

__all__ = ["AppError", "ExitCode", "Face", "HeadPose", "PoseFrame", "Tracker", "Video",
           "__version__", "estimate", "open_video"]

_API = ("Face", "HeadPose", "PoseFrame", "Tracker", "Video", "estimate", "open_video")


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("asgpose")
    except metadata.PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
        from asgpose import __version__

        return __version__


def __getattr__(name: str) -> Any:
    if name in _API:
        from . import api

        return getattr(api, name)
    if name in ("AppError", "ExitCode"):
        from . import errors

        return getattr(errors, name)
    if name == "__version__":
        return _version()
    raise AttributeError(f"module 'asgapp' has no attribute {name!r}")
