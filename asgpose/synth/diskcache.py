"""Arrays that rendering processes keep on disk between runs: the prepared textures
(:mod:`asgpose.synth.textures`), the parsed proxy meshes (:mod:`asgpose.synth.mh_formats`) and
the arrays that :mod:`asgpose.synth.makehuman` derives from the asset files.

Every ``asgpose synth`` worker is a fresh process that prepares the same ~44 textures and
parses the same ~21 proxy meshes before its first image: ~4 s of a 30 s run. An entry is the
result itself, keyed by the source file's absolute path, size and modification time, the
entry's format version and the caller's parameters, so a hit hands back the same arrays. An
unreadable entry is built again, a cache that cannot be written is skipped, and entries are
written atomically (another process sees a whole entry or none).

``$ASGPOSE_SYNTH_CACHE`` moves the cache (``off`` turns it off); the default is
``$XDG_CACHE_HOME/asgpose`` (``~/.cache/asgpose``), one folder per kind.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from asgpose.atomic import atomic_path

#: Environment variable naming the cache's root folder ("off": no cache).
CACHE_ENV = "ASGPOSE_SYNTH_CACHE"
_OFF = ("", "off", "0", "none")


def cache_root() -> Path | None:
    """``$ASGPOSE_SYNTH_CACHE``, else ``$XDG_CACHE_HOME/asgpose`` (``~/.cache/asgpose``);
    None when the variable says "off"."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "asgpose"


def cache_dir(kind: str) -> Path | None:
    """The folder of one kind of entry (``textures``, ``meshes``); None when off."""
    root = cache_root()
    return None if root is None else root / kind


def entry_path(kind: str, source: str | Path, fmt: int, *params: object) -> Path | None:
    """The entry for ``source`` as built by format ``fmt`` with ``params``; None when the
    cache is off or ``source`` cannot be stat'ed (then nothing is cached)."""
    folder = cache_dir(kind)
    if folder is None:
        return None
    try:
        st = os.stat(source)
    except OSError:
        return None
    key = "\0".join([str(fmt), os.path.abspath(source), str(st.st_size), str(st.st_mtime_ns),
                     *map(str, params)])
    return folder / (hashlib.sha256(key.encode()).hexdigest()[:32] + ".npz")


def load_entry(entry: Path | None) -> dict[str, np.ndarray] | None:
    """The arrays of an entry, or None when it is missing or unreadable."""
    if entry is None or not entry.is_file():
        return None
    try:
        with np.load(entry, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError):
        return None


def save_entry(entry: Path | None, arrays: Mapping[str, np.ndarray]) -> None:
    """Write an entry atomically; a cache that cannot be written is skipped."""
    if entry is None:
        return
    try:
        with atomic_path(entry) as part, open(part, "wb") as f:
            np.savez(f, **arrays)
    except OSError:
        pass


def cached(entry: Path | None, build: Callable[[], dict[str, np.ndarray]],
           valid: Callable[[dict[str, np.ndarray]], bool] = lambda _: True,
           ) -> dict[str, np.ndarray]:
    """The entry's arrays when it holds valid ones, else ``build()``'s, written to it."""
    got = load_entry(entry)
    if got is not None and valid(got):
        return got
    arrays = build()
    save_entry(entry, arrays)
    return arrays
