"""Integrator backstepping, exactly eq. (4.21) of the thesis.

With e = x1 − x1d, x2d = −e + ẋ1d, z = x2 − x2d and V2 = e²/2 + z²/2 (4.16), the law

    U = (1/g2) [ −N (x2 + x1 − x1d − ẋ1d) + ẍ1d − f2(x1, x2) ],   N > 1       (4.20)

makes V̇2 = −e² − (N − 1) z² < 0 on the model it was derived for (4.18). The gain on e is
fixed at 1 by the derivation and nothing integrates the error: a model error (say, in
the load mass) leaves a steady error (MODEL-NOTES §5).

The model the law inverts is the controller's own (``model``), by default the plant's
preset; give it a different preset to study model error.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator

from hamlab._jit import inline_jit, jit
from hamlab.control._settings import build
from hamlab.control.base import Controller, ControllerSettings, FloatArray
from hamlab.control.signals import M_OMEGA, M_THETA, R_ACCEL, R_ANGLE, R_RATE
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.plant import thesis_dynamics as thesis


@jit
def backstepping_law(
    x1: float,
    x2: float,
    x1d: float,
    x1d_dot: float,
    x1d_ddot: float,
    gain: float,
    model: FloatArray,
) -> float:
    """Eq. (4.20)/(4.21): U from the state, the reference and its derivatives."""
    u_prime = -gain * (x2 + x1 - x1d - x1d_dot) + x1d_ddot
    return (u_prime - thesis.f2(x1, x2, model)) / thesis.g2(x1, model)


#: Where the gain N sits in the packed parameters: after the packed thesis model, which
#: comes first so that the law reads it in place (no slice per sample).
P_GAIN = thesis.N_PACKED


@inline_jit
def backstepping_core(
    p: FloatArray, s: FloatArray, m: FloatArray, ref: FloatArray, t: float, dt: float
) -> float:
    """(4.21) in the loop's uniform signature: ``p`` = (the packed thesis model, N)."""
    return backstepping_law(m[M_THETA], m[M_OMEGA], ref[R_ANGLE], ref[R_RATE], ref[R_ACCEL], p[P_GAIN], p)


def lyapunov_v2(x1: FloatArray, x2: FloatArray, x1d: FloatArray, x1d_dot: FloatArray) -> FloatArray:
    """V2 = e²/2 + z²/2 of eq. (4.16), with e = x1 − x1d and z = x2 + e − ẋ1d."""
    e = np.asarray(x1) - np.asarray(x1d)
    z = np.asarray(x2) + e - np.asarray(x1d_dot)
    return np.asarray(0.5 * e**2 + 0.5 * z**2)


class BacksteppingSettings(ControllerSettings):
    """The thesis law's gain N (> 1, eq. 4.18) and its sample period."""

    gain: float
    sample_period_s: float = Field(gt=0.0, le=1.0)

    @field_validator("gain")
    @classmethod
    def _gain(cls, v: float) -> float:
        if not v > 1.0:
            raise ValueError("the backstepping gain N must exceed 1: eq. (4.18) needs N > 1")
        return v


class Backstepping(Controller):
    """The thesis's integrator-backstepping law (4.21) with gain N.

    Examples
    --------
    >>> from hamlab.control import Backstepping, Measurement, ReferenceSample
    >>> ctrl = Backstepping(gain=10.0, sample_period_s=0.001)
    >>> u = ctrl.step(0.0, Measurement(0.0, 0.0), ReferenceSample(0.0))
    >>> round(u, 1)  # at rest on target the law holds the load: the static balance
    -145.9
    """

    name = "backstepping"
    output_unit = "N"
    requires = ("theta_rad", "omega_rad_per_s")
    law_function = backstepping_core
    uses_interval = False

    def __init__(self, gain: float, sample_period_s: float, model: RigParams | None = None) -> None:
        object.__setattr__(self, "model", model if model is not None else load_preset("thesis"))
        object.__setattr__(self, "_packed_model", thesis.pack(self.model))
        super().__init__(
            build(BacksteppingSettings, "backstepping", gain=gain, sample_period_s=sample_period_s)
        )

    def pack(self, settings: BacksteppingSettings) -> FloatArray:
        return np.concatenate([self._packed_model, [settings.gain]])

    @classmethod
    def from_params(cls, params: RigParams, model: RigParams | None = None) -> Backstepping:
        b = params.controller.backstepping
        return cls(b.gain, b.sample_period_s, model if model is not None else params)
