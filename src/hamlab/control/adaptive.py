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
The adaptation is integrated once per sample (forward Euler over the actual interval).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from hamlab._jit import inline_jit, jit
from hamlab.control._settings import build
from hamlab.control.base import Controller, ControllerSettings, FloatArray
from hamlab.control.signals import M_OMEGA, M_THETA, R_ACCEL, R_ANGLE, R_RATE
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.plant import thesis_dynamics as thesis

# The packed thesis model comes first (the law reads it in place), then the four gains.
A_K1, A_K2, A_GAMMA, A_BOUND = range(thesis.N_PACKED, thesis.N_PACKED + 4)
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


@inline_jit
def adaptive_core(p: FloatArray, s: FloatArray, m: FloatArray, ref: FloatArray, t: float, dt: float) -> float:
    """The adaptive law in the loop's uniform signature: ``p`` = (model, k1, k2, γ, bound)."""
    return adaptive_step(p, s, m[M_THETA], m[M_OMEGA], ref[R_ANGLE], ref[R_RATE], ref[R_ACCEL], p, dt)


class AdaptiveSettings(ControllerSettings):
    """Gains on the angle and rate errors (1/s), adaptation gain γ, the estimate's bound."""

    k1_per_s: float = Field(gt=0.0)
    k2_per_s: float = Field(gt=0.0)
    adaptation_gain: float = Field(ge=0.0)
    load_torque_bound_n_m: float = Field(gt=0.0)
    sample_period_s: float = Field(gt=0.0, le=1.0)


class AdaptiveBackstepping(Controller):
    """Generalised backstepping with an adaptive load-torque estimate (see module doc)."""

    name = "adaptive"
    output_unit = "N"
    requires = ("theta_rad", "omega_rad_per_s")
    diagnostic_names = ("load_torque_estimate_n_m",)
    diagnostic_index = (A_THETA,)
    law_function = adaptive_core

    def __init__(
        self,
        k1_per_s: float,
        k2_per_s: float,
        adaptation_gain: float,
        load_torque_bound_n_m: float,
        sample_period_s: float,
        model: RigParams | None = None,
    ) -> None:
        object.__setattr__(self, "model", model if model is not None else load_preset("thesis"))
        object.__setattr__(self, "_model", thesis.pack(self.model))
        super().__init__(
            build(
                AdaptiveSettings,
                "adaptive backstepping",
                k1_per_s=k1_per_s,
                k2_per_s=k2_per_s,
                adaptation_gain=adaptation_gain,
                load_torque_bound_n_m=load_torque_bound_n_m,
                sample_period_s=sample_period_s,
            )
        )

    def pack(self, settings: AdaptiveSettings) -> FloatArray:
        gains = [
            settings.k1_per_s,
            settings.k2_per_s,
            settings.adaptation_gain,
            settings.load_torque_bound_n_m,
        ]
        return np.concatenate([self._model, gains])  # the model first: the law reads it in place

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
