"""Generalised backstepping: gains on both error states and an adaptive load term.

With e = x1 − x1d, a virtual rate x2d = −k1 e + ẋ1d and z = x2 − x2d, the plant
ẋ2 = f2 + g2 U + φ(x1) ϑ carries an unknown constant ϑ: the gravity torque the model
misses (a load heavier or lighter than modelled), with regressor φ = −sin(π/4 + x1)/I.
The law

    U' = −(k1 + k2) z − e + k1² e + ẍ1d − φ ϑ̂,   U = (U' − f2)/g2,   dϑ̂/dt = γ z φ

gives ė = z − k1 e and ż = −k2 z − e + φ (ϑ − ϑ̂). With the Lyapunov function

    V = e²/2 + z²/2 + (ϑ − ϑ̂)²/(2γ)

its derivative is V̇ = −k1 e² − k2 z² + (ϑ − ϑ̂)(z φ − ϑ̂̇/γ) = −k1 e² − k2 z² ≤ 0, so e, z and
ϑ̂ stay bounded and, V̇ being uniformly continuous along bounded trajectories, e and z tend
to zero (Barbalat): the steady error a load error leaves under the thesis law (MODEL-NOTES
§5) is removed. With k1 = 1, k2 = N − 1 and γ = 0 the law is exactly the thesis's (4.20)
(the tests check it); γ = 0 alone gives the non-adaptive generalisation. ϑ̂ is kept in
[−bound, bound] by projection, which preserves V̇ ≤ 0 while the true ϑ lies within it.
The adaptation is integrated once per sample (forward Euler, the controller's period).
"""

from __future__ import annotations

import math

import numpy as np

from hamlab._jit import jit
from hamlab.control.base import (
    KIND_ADAPTIVE,
    Controller,
    FloatArray,
    KernelSpec,
    Measurement,
    ReferenceSample,
)
from hamlab.errors import ConfigError
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.plant import thesis

A_K1, A_K2, A_GAMMA, A_BOUND = range(4)
A_THETA = 0


@jit
def adaptive_law(
    x1: float,
    x2: float,
    x1d: float,
    dx1d: float,
    ddx1d: float,
    cp: FloatArray,
    theta_hat: float,
    model: FloatArray,
) -> float:
    """U of the generalised law for the current estimate ``theta_hat``."""
    k1 = cp[A_K1]
    e = x1 - x1d
    z = x2 + k1 * e - dx1d
    phi = -math.sin(math.pi / 4 + x1) / model[thesis.I_INERTIA]
    u_prime = -(k1 + cp[A_K2]) * z - e + k1 * k1 * e + ddx1d - phi * theta_hat
    return float((u_prime - thesis.f2(x1, x2, model)) / thesis.g2(x1, model))


@jit
def adaptive_step(
    cp: FloatArray,
    cst: FloatArray,
    x1: float,
    x2: float,
    x1d: float,
    dx1d: float,
    ddx1d: float,
    model: FloatArray,
    dt: float,
) -> float:
    """One sample: the law's output, then the estimate's update (stored in ``cst``)."""
    u = adaptive_law(x1, x2, x1d, dx1d, ddx1d, cp, cst[A_THETA], model)
    z = x2 + cp[A_K1] * (x1 - x1d) - dx1d
    phi = -math.sin(math.pi / 4 + x1) / model[thesis.I_INERTIA]
    th = cst[A_THETA] + dt * cp[A_GAMMA] * z * phi
    cst[A_THETA] = min(max(th, -cp[A_BOUND]), cp[A_BOUND])
    return u


class AdaptiveBackstepping(Controller):
    """Generalised backstepping with an adaptive load-torque estimate (see module doc)."""

    name = "adaptive"

    def __init__(
        self,
        k1_per_s: float,
        k2_per_s: float,
        adaptation_gain: float,
        load_torque_bound_n_m: float,
        sample_period_s: float,
        model: RigParams | None = None,
    ) -> None:
        super().__init__(sample_period_s)
        for name, v, ok in (
            ("k1_per_s", k1_per_s, k1_per_s > 0),
            ("k2_per_s", k2_per_s, k2_per_s > 0),
            ("adaptation_gain", adaptation_gain, adaptation_gain >= 0),
            ("load_torque_bound_n_m", load_torque_bound_n_m, load_torque_bound_n_m > 0),
        ):
            if not (math.isfinite(v) and ok):
                raise ConfigError(
                    f"adaptive backstepping {name} = {v!r} is invalid (gains > 0, adaptation >= 0)"
                )
        self.model = model if model is not None else load_preset("thesis")
        self._model = thesis.pack(self.model)
        self._cp = np.array([k1_per_s, k2_per_s, adaptation_gain, load_torque_bound_n_m], dtype=float)
        self._state = np.zeros(1)
        self._t_prev: float | None = None

    @classmethod
    def from_params(cls, params: RigParams, model: RigParams | None = None) -> AdaptiveBackstepping:
        a = params.controller.adaptive
        return cls(
            a.k1_per_s,
            a.k2_per_s,
            a.adaptation_gain,
            a.load_torque_bound_n_m,
            a.sample_period_s,
            model if model is not None else params,
        )

    @classmethod
    def thesis_equivalent(
        cls, gain: float, sample_period_s: float, model: RigParams | None = None
    ) -> AdaptiveBackstepping:
        """k1 = 1, k2 = N − 1, no adaptation: the thesis law (4.20)."""
        return cls(1.0, gain - 1.0, 0.0, 1.0, sample_period_s, model)

    @property
    def load_torque_estimate_n_m(self) -> float:
        """ϑ̂: the gravity torque amplitude the model was missing, as estimated so far."""
        return float(self._state[A_THETA])

    @property
    def params_vector(self) -> FloatArray:
        return self._cp.copy()

    def reset(self, *, seed: int | None = None) -> None:
        self._state[:] = 0.0
        self._t_prev = None

    def step(self, t_s: float, measurement: Measurement, reference: ReferenceSample) -> float:
        dt = self.sample_period_s if self._t_prev is None else t_s - self._t_prev
        if not dt > 0:
            raise ConfigError(f"adaptive step at t_s = {t_s!r}: time must increase")
        self._t_prev = t_s
        return float(
            adaptive_step(
                self._cp,
                self._state,
                measurement.theta_rad,
                measurement.omega_rad_per_s,
                reference.angle_rad,
                reference.rate_rad_per_s,
                reference.accel_rad_per_s2,
                self._model,
                dt,
            )
        )

    def kernel_spec(self) -> KernelSpec:
        return KernelSpec(KIND_ADAPTIVE, self._cp.copy(), self._state.copy(), self._model.copy())
