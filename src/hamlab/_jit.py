"""The one place numba is configured.

``error_model="numpy"`` makes a division by zero give inf/nan (which the loop detects as
divergence) instead of raising, and so removes a branch from every division in the hot
loop. No fast-math: the loop relies on IEEE inf/nan to detect divergence.

``cache=True`` keeps compiled code across processes. Numba keys its cache on the file
of each function only, so a loop compiled with an old version of a function it calls
from another file would be reused; hamlab therefore caches in a directory named after a
fingerprint of all its sources (under ``NUMBA_CACHE_DIR`` if set, else the user's cache
directory), and any change to any source compiles afresh. The fingerprint is of the
sources' content, not their modification times, so a fresh clone (CI) or a reinstall of
the same code finds the cache it left.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba import njit

_PACKAGE_ROOT = Path(__file__).resolve().parent


def _source_fingerprint(root: Path = _PACKAGE_ROOT) -> str:
    """A digest of numba's version and every ``*.py`` under ``root``: each file's path
    relative to ``root`` and the sha256 of its bytes, in sorted path order.

    The same sources give the same fingerprint wherever and whenever they were written;
    it reads the package's sources once, at import (a few milliseconds).
    """
    h = hashlib.sha256(numba.__version__.encode())
    files = sorted((f.relative_to(root).as_posix(), f) for f in root.rglob("*.py"))
    for rel, f in files:
        h.update(rel.encode() + b"\0" + hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def _cache_dir() -> Path:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME")
    root = Path(base) if base else Path.home() / ".cache"
    sub = Path("hamlab-numba") if not os.environ.get("NUMBA_CACHE_DIR") else Path("hamlab")
    return root / sub / _source_fingerprint()


def _prune(cache_dir: Path, keep: int = 4) -> None:
    """Drop caches of older hamlab sources (each source change makes a new directory)."""
    import shutil

    try:
        siblings = sorted(
            (d for d in cache_dir.parent.iterdir() if d.is_dir() and d != cache_dir),
            key=lambda d: d.stat().st_mtime,
            reverse=True,
        )
        for old in siblings[keep - 1 :]:
            shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass  # another process may be pruning too, or the directory is read-only


CACHE_DIR = _cache_dir()
if CACHE_DIR.parent.is_dir():
    _prune(CACHE_DIR)
setattr(numba.config, "CACHE_DIR", str(CACHE_DIR))  # noqa: B010 (untyped module attribute)

JIT_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy"}

F = TypeVar("F", bound=Callable[..., Any])


def jit(func: F) -> F:
    """Compile ``func`` with numba; the original stays available as ``func.py_func``."""
    return cast(F, njit(**JIT_OPTIONS)(func))


def inline_jit(func: F) -> F:
    """As :func:`jit`, inlined into its numba callers at numba's IR level: for the loop's
    small per-sample parts, whose call overhead would otherwise cost as much as their work."""
    return cast(F, njit(inline="always", **JIT_OPTIONS)(func))


def parallel_jit(func: F) -> F:
    """As :func:`jit`, with ``prange`` loops run on all cores."""
    return cast(F, njit(parallel=True, **JIT_OPTIONS)(func))


def python_version(func: Callable[..., Any]) -> Callable[..., Any]:
    """The uncompiled source of a :func:`jit` function (for slow reference loops)."""
    return cast(Callable[..., Any], getattr(func, "py_func", func))
