"""The simulated sensors: the angle potentiometer + A/D channel, and the rig twin's
rod potentiometer and line pressures.

The potentiometer's travel is centred on the joint's mid angle (θ = 0). A reading is
the true angle plus optional Gaussian noise, saturated at the ends of the travel and
quantised mid-tread to one LSB = travel / 2^bits (16 bits over 250° is 0.0038°). The rod
position and the pressures are read ideally where the plant has them (NaN otherwise).
The angular velocity is not a reading: the estimator (:mod:`hamlab.control.estimators`)
makes it, unless ``velocity = "true"`` hands the plant's true rate through (an ideal
tachometer, for analysis).

Noise: a run with seed s draws its samples from numba's generator seeded with the
first word of ``SeedSequence(s)`` (variant b of a batch: the b-th word), sample by
sample, in the compiled loop and in the plain loop alike, so a batch of one and a single
run with the same seed see the same noise.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import inline_jit, jit
from hamlab.control.estimators import estimator_for
from hamlab.control.signals import M_OMEGA, M_THETA, N_SIGNALS
from hamlab.params.models import SensorParams

FloatArray = npt.NDArray[np.float64]

Q_LSB, Q_HALF_TRAVEL, Q_VEL_TRUE = range(3)


def pack_sensor(params: SensorParams) -> FloatArray:
    """The sensor's parameters as the float64 vector :func:`read_sensors` takes."""
    return np.array(
        [params.resolution_rad, params.travel_rad / 2.0, 1.0 if params.velocity == "true" else 0.0]
    )


@inline_jit
def quantise_angle(theta: float, noise: float, q: FloatArray) -> float:
    """The potentiometer's reading: noisy, saturated at the travel, quantised."""
    y = theta + noise
    half = q[Q_HALF_TRAVEL]
    y = min(max(y, -half), half)
    lsb = q[Q_LSB]
    return float(math.floor(y / lsb + 0.5) * lsb)


@inline_jit
def sense(signals: FloatArray, noise: float, q: FloatArray) -> None:
    """The plant's true signals become the sensors' reading, in place (same layout)."""
    signals[M_THETA] = quantise_angle(signals[M_THETA], noise, q)
    if q[Q_VEL_TRUE] == 0.0:
        signals[M_OMEGA] = np.nan


@inline_jit
def read_sensors(truth: FloatArray, noise: float, q: FloatArray, reading: FloatArray) -> None:
    """A reading vector from the plant's true signals (same layout): :func:`sense` on a copy."""
    for i in range(N_SIGNALS):
        reading[i] = truth[i]
    sense(reading, noise, q)


@inline_jit
def noise_draw(std: float) -> float:
    """One noise sample from numba's generator (seeded by :func:`seed_noise`)."""
    if std > 0.0:
        return float(np.random.normal(0.0, std))  # noqa: NPY002 (numba: per-thread state)
    return 0.0


@jit
def seed_noise(stream_seed: int) -> None:
    np.random.seed(stream_seed)  # noqa: NPY002 (numba: per-thread state)


@jit
def noise_samples(stream_seed: int, n: int, std: float) -> FloatArray:
    """The n samples a run seeded with ``stream_seed`` draws (what the plain loop replays)."""
    out = np.zeros(n)
    if std > 0.0:
        np.random.seed(stream_seed)  # noqa: NPY002
        for i in range(n):
            out[i] = np.random.normal(0.0, std)  # noqa: NPY002
    return out


def stream_seeds(seed: int | None, n: int) -> npt.NDArray[np.int64]:
    """The noise stream seed of each of n runs from one user seed (None: fresh entropy).

    A seed follows :func:`hamlab.params.base.check_seed`: an integer in [0, 2³² − 1].
    """
    from hamlab.params.base import check_seed

    ss = np.random.SeedSequence(None if seed is None else check_seed(seed))
    return ss.generate_state(n, dtype=np.uint32).astype(np.int64)


class Sensor:
    """The angle sensor and its estimator, as one stateful object (reset/read lifecycle).

    A convenience for scripts: loops use :func:`read_sensors` and an estimator apart.
    """

    def __init__(self, params: SensorParams, sample_period_s: float) -> None:
        self.params = params
        self.sample_period_s = float(sample_period_s)
        self.packed = pack_sensor(params)
        self.estimator = estimator_for(params)
        self._rng = np.random.default_rng(0)

    def reset(self, *, seed: int | None = None) -> None:
        self.estimator.reset()
        self._rng = np.random.default_rng(seed)

    def read(
        self, theta_rad: float, omega_rad_per_s: float, noise_rad: float | None = None
    ) -> tuple[float, float]:
        """(θ_meas, ω_meas) for the true angle and rate."""
        if noise_rad is None:
            noise_rad = (
                float(self._rng.normal(0.0, self.params.noise_std_rad)) if self.params.noise_std_rad else 0.0
            )
        truth = np.full(N_SIGNALS, np.nan)
        truth[M_THETA], truth[M_OMEGA] = theta_rad, omega_rad_per_s
        reading = np.empty(N_SIGNALS)
        read_sensors(truth, float(noise_rad), self.packed, reading)
        m = self.estimator.estimate(reading, self.sample_period_s)
        return float(m[M_THETA]), float(m[M_OMEGA])
