"""The signal vectors every loop passes between its parts (one layout, one meaning).

A *reading* is what the sensors give at a sample; a *measurement* is what the
controller sees, after the estimator (the angular velocity, which no sensor on the rig
gives, is estimated). Both are float64 vectors of :data:`N_SIGNALS` entries laid out as
:data:`SIGNAL_NAMES`; a signal that is not measured is NaN. The reference is a vector of
angle, rate and acceleration.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

M_THETA, M_OMEGA, M_ROD, M_PB, M_PT = range(5)
N_SIGNALS = 5
SIGNAL_NAMES = (
    "theta_rad",
    "omega_rad_per_s",
    "rod_position_m",
    "biceps_pressure_pa",
    "triceps_pressure_pa",
)
R_ANGLE, R_RATE, R_ACCEL = range(3)
N_REFERENCE = 3


class Measurement(NamedTuple):
    """What the controller sees at a sample: the sensed angle and angular velocity, and
    on the rig twin the actuator rod's position (its feedback potentiometer) and the two
    line pressures (NaN where not measured)."""

    theta_rad: float
    omega_rad_per_s: float
    rod_position_m: float = math.nan
    biceps_pressure_pa: float = math.nan
    triceps_pressure_pa: float = math.nan

    def to_vector(self) -> FloatArray:
        return np.array(self, dtype=np.float64)

    @classmethod
    def from_vector(cls, v: FloatArray) -> Measurement:
        return cls(*(float(x) for x in v[:N_SIGNALS]))


class ReferenceSample(NamedTuple):
    """The reference at a sample, with the derivatives backstepping needs."""

    angle_rad: float
    rate_rad_per_s: float = 0.0
    accel_rad_per_s2: float = 0.0

    def to_vector(self) -> FloatArray:
        return np.array(self, dtype=np.float64)


def as_measurement_vector(measurement: Measurement | npt.ArrayLike) -> FloatArray:
    """A :class:`Measurement` or a vector, as a vector of :data:`N_SIGNALS` floats."""
    if isinstance(measurement, Measurement):
        return measurement.to_vector()
    v = np.asarray(measurement, dtype=np.float64).reshape(-1)
    if v.size < N_SIGNALS:
        v = np.concatenate([v, np.full(N_SIGNALS - v.size, np.nan)])
    return v


def as_reference_vector(reference: ReferenceSample | npt.ArrayLike) -> FloatArray:
    if isinstance(reference, ReferenceSample):
        return reference.to_vector()
    v = np.asarray(reference, dtype=np.float64).reshape(-1)
    if v.size < N_REFERENCE:
        v = np.concatenate([v, np.zeros(N_REFERENCE - v.size)])
    return v


def input_column(kind: str, unit: str) -> str:
    """The name every record (a simulation's, a rig run's) gives the input's ``kind``
    ("command": what the law asked; "applied": what went out) in ``unit``:
    ``input_applied_v`` for volts, ``_n`` for the thesis's force U, ``_m`` for a rod
    position."""
    if kind not in ("command", "applied"):
        raise ValueError(f"input column kind {kind!r}: expected 'command' or 'applied'")
    return f"input_{kind}_{unit.lower()}"
