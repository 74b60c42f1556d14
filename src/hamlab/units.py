"""Unit conversions used at the edges (CLI flags, files, plot labels).

Everything inside hamlab is SI; these helpers are the only place degrees, inches and
pounds appear.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import numpy.typing as npt

INCH_M = 0.0254
POUND_KG = 0.45359237
POUND_FORCE_N = 4.4482216152605
LBF_PER_IN_TO_N_PER_M = POUND_FORCE_N / INCH_M
STANDARD_GRAVITY_M_PER_S2 = 9.80665

T = TypeVar("T", float, npt.NDArray[np.float64])


def deg_to_rad(value_deg: T) -> T:
    """Degrees to radians, for scalars and arrays."""
    return value_deg * (math.pi / 180.0)


def rad_to_deg(value_rad: T) -> T:
    """Radians to degrees, for scalars and arrays."""
    return value_rad * (180.0 / math.pi)
