"""The angle sensor: potentiometer + A/D channel, and the velocity the controller gets.

The potentiometer's travel is centred on the joint's mid angle (θ = 0). A reading is
the true angle plus optional Gaussian noise, saturated at the ends of the travel and
quantised mid-tread to one LSB = travel / 2^bits (16 bits over 250° is 0.0038°).
Velocity is either the true state (an ideal observer, for analysis) or the backward
difference of successive readings through a first-order low-pass, discretised exactly:
α = 1 − exp(−2π f_c T).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import jit
from hamlab.params.models import SensorParams

FloatArray = npt.NDArray[np.float64]

Q_LSB, Q_HALF_TRAVEL, Q_VEL_MODE, Q_ALPHA, Q_PERIOD = range(5)
ST_PREV, ST_VEL, ST_INIT = range(3)


def pack_sensor(params: SensorParams, sample_period_s: float) -> FloatArray:
    """The sensor's parameters as the float64 vector :func:`measure` takes."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * params.velocity_cutoff_hz * sample_period_s)
    mode = 0.0 if params.velocity == "true" else 1.0
    return np.array([params.resolution_rad, params.travel_rad / 2.0, mode, alpha, sample_period_s])


@jit
def measure(theta: float, omega: float, noise: float, q: FloatArray, st: FloatArray) -> tuple[float, float]:
    """One reading (θ_meas, ω_meas); updates the sensor state ``st`` in place."""
    y = theta + noise
    half = q[Q_HALF_TRAVEL]
    y = min(max(y, -half), half)
    lsb = q[Q_LSB]
    y = math.floor(y / lsb + 0.5) * lsb
    if q[Q_VEL_MODE] == 0.0:
        return y, omega
    if st[ST_INIT] == 0.0:
        st[ST_PREV] = y
        st[ST_VEL] = 0.0
        st[ST_INIT] = 1.0
    raw = (y - st[ST_PREV]) / q[Q_PERIOD]
    st[ST_VEL] += q[Q_ALPHA] * (raw - st[ST_VEL])
    st[ST_PREV] = y
    return y, st[ST_VEL]


def noise_sequence(params: SensorParams, n: int, seed: int | None) -> FloatArray:
    """The n noise samples (rad) a single run with this seed uses; zeros when noise is off.

    Single runs draw from numpy's PCG64 so that the plain-Python loop can replay them;
    batch runs draw inside the compiled loop (see :func:`hamlab.sim.kernel.run_batch_states`).
    """
    if params.noise_std_rad == 0.0:
        return np.zeros(n)
    return np.random.default_rng(seed).normal(0.0, params.noise_std_rad, n)


class Sensor:
    """Stateful wrapper over :func:`measure` with seeded noise (reset/read lifecycle)."""

    def __init__(self, params: SensorParams, sample_period_s: float) -> None:
        self.params = params
        self.sample_period_s = float(sample_period_s)
        self.packed = pack_sensor(params, self.sample_period_s)
        self._state = np.zeros(3)
        self._rng = np.random.default_rng(0)

    def reset(self, *, seed: int | None = None) -> None:
        self._state[:] = 0.0
        self._rng = np.random.default_rng(seed)

    def read(
        self, theta_rad: float, omega_rad_per_s: float, noise_rad: float | None = None
    ) -> tuple[float, float]:
        if noise_rad is None:
            noise_rad = (
                float(self._rng.normal(0.0, self.params.noise_std_rad)) if self.params.noise_std_rad else 0.0
            )
        y, v = measure(theta_rad, omega_rad_per_s, noise_rad, self.packed, self._state)
        return float(y), float(v)
