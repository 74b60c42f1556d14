"""Estimators: what turns sensor readings into the controller's measurement.

The rig has no tachometer, so the angular velocity is estimated. An estimator is a part
of the loop on the controller's side, replaceable (by an observer, say), and runs the
same in the compiled fast path and the plain loop: :func:`estimate` is its numba core.

* :class:`FilteredDifference`: the backward difference of successive angle readings
  through a first-order low-pass at ``cutoff_hz``, discretised exactly over the actual
  interval dt: α = 1 − exp(−2π f_c dt), v_k = v_{k−1} + α ((y_k − y_{k−1})/dt − v_{k−1}).
* :class:`IdealVelocity`: passes a measured velocity through (a tachometer; in
  simulation the plant's true rate, an ideal observer for analysis). Where the reading
  has no velocity it is NaN, which the interlocks trip on.

Every other signal (angle, rod position, pressures) passes through unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from hamlab._jit import inline_jit
from hamlab.control.signals import M_OMEGA, M_THETA, N_SIGNALS, FloatArray
from hamlab.errors import ConfigError
from hamlab.params.models import SensorParams

E_IDEAL, E_DIFFERENCE = 0, 1
Q_KIND, Q_OMEGA_C, Q_DT, Q_ALPHA = range(4)
ST_PREV, ST_VEL, ST_INIT = range(3)


@inline_jit
def estimate(q: FloatArray, st: FloatArray, reading: FloatArray, dt: float, out: FloatArray) -> None:
    """The measurement from a reading into ``out``; updates the estimator state ``st``."""
    for i in range(N_SIGNALS):
        out[i] = reading[i]
    kind = q[Q_KIND]
    if kind == E_DIFFERENCE:
        y = reading[M_THETA]
        if st[ST_INIT] == 0.0:
            st[ST_PREV] = y
            st[ST_VEL] = 0.0
            st[ST_INIT] = 1.0
        # α at the nominal interval is computed once (:meth:`Estimator.at_interval`)
        alpha = q[Q_ALPHA] if dt == q[Q_DT] else 1.0 - math.exp(-q[Q_OMEGA_C] * dt)
        st[ST_VEL] += alpha * ((y - st[ST_PREV]) / dt - st[ST_VEL])
        st[ST_PREV] = y
        out[M_OMEGA] = st[ST_VEL]
    elif kind != E_IDEAL:
        out[M_OMEGA] = np.nan


class Estimator:
    """Base of the estimators: packed settings ``q``, state, reset/estimate lifecycle."""

    name = "estimator"

    def __init__(self, q: FloatArray) -> None:
        self.q = np.ascontiguousarray(q, dtype=np.float64)
        self.state = np.zeros(3)
        self._out = np.zeros(N_SIGNALS)

    def reset(self) -> None:
        self.state[:] = 0.0

    def at_interval(self, dt_s: float) -> None:
        """Precompute the filter's α for the nominal interval (only a speed-up: the
        estimate is the same at any interval)."""
        self.q[Q_DT] = float(dt_s)
        self.q[Q_ALPHA] = 1.0 - math.exp(-self.q[Q_OMEGA_C] * float(dt_s))

    def warm_up(self) -> None:
        """Compile the core now on scratch copies (see :meth:`Controller.warm_up`)."""
        estimate(self.q, self.state.copy(), np.zeros(N_SIGNALS), 1e-3, np.empty(N_SIGNALS))

    def estimate(self, reading: FloatArray, dt_s: float) -> FloatArray:
        """The controller's measurement vector for this reading (a new array)."""
        out = np.empty(N_SIGNALS)
        estimate(self.q, self.state, np.asarray(reading, dtype=np.float64), float(dt_s), out)
        return out


class FilteredDifference(Estimator):
    """Velocity from the filtered backward difference of the angle (see module doc)."""

    name = "filtered-difference"

    def __init__(self, cutoff_hz: float) -> None:
        if not (isinstance(cutoff_hz, float | int) and math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ConfigError(f"velocity cutoff_hz = {cutoff_hz!r} is invalid: expected a number > 0")
        self.cutoff_hz = float(cutoff_hz)
        super().__init__(np.array([E_DIFFERENCE, 2.0 * math.pi * self.cutoff_hz, np.nan, np.nan]))


class IdealVelocity(Estimator):
    """Pass a measured velocity through (see module doc)."""

    name = "ideal"

    def __init__(self) -> None:
        super().__init__(np.array([E_IDEAL, 0.0, np.nan, np.nan]))


def estimator_for(sensor: SensorParams) -> Estimator:
    """The estimator a preset's ``[sensor]`` asks for (``velocity = "difference"|"true"``)."""
    if sensor.velocity == "difference":
        return FilteredDifference(sensor.velocity_cutoff_hz)
    return IdealVelocity()
