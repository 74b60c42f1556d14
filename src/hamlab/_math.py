"""Small formulas used by several layers, written once (numba-compiled, scalar or array)."""

from __future__ import annotations

from typing import Any

from hamlab._jit import jit


@jit
def quadratic(x: Any, a0: float, a1: float, a2: float) -> Any:
    """a0 + a1 x + a2 x²: the stiffness K(x) and damping C(v) of eq. (3.8)."""
    return a0 + x * (a1 + x * a2)
