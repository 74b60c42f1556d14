"""The one place numba is configured.

``error_model="numpy"`` makes a division by zero give inf/nan (which the loop detects as
divergence) instead of raising, and so removes a branch from every division in the hot
loop. ``cache=True`` keeps compiled code across processes (next to the sources, or in
``NUMBA_CACHE_DIR``). No fast-math: the loop relies on IEEE inf/nan to detect divergence.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

JIT_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy"}

F = TypeVar("F", bound=Callable[..., Any])


def jit(func: F) -> F:
    """Compile ``func`` with numba; the original stays available as ``func.py_func``."""
    return cast(F, njit(**JIT_OPTIONS)(func))


def parallel_jit(func: F) -> F:
    """As :func:`jit`, with ``prange`` loops run on all cores."""
    return cast(F, njit(parallel=True, **JIT_OPTIONS)(func))


def python_version(func: Callable[..., Any]) -> Callable[..., Any]:
    """The uncompiled source of a :func:`jit` function (for slow reference loops)."""
    return cast(Callable[..., Any], getattr(func, "py_func", func))
