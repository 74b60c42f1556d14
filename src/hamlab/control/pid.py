"""A digital PID as it is configured on a rig.

Per sample k (period T, or the injected time step)::

    e_k = s (r_k − y_k)                      s = +1 direct action, −1 reverse action
    D_k = (T_f D_{k−1} − K_d s (y_k − y_{k−1})) / (T_f + T)    derivative on measurement,
                                             first-order filter, backward Euler
    v_k = K_p e_k + I_k + D_k,   u_k = clip(v_k, u_min, u_max)
    I_{k+1} = I_k + K_i T e_k                (integrator, forward Euler)

Anti-windup: ``clamp`` stops integrating while the output is saturated and the error
pushes it further; ``back-calculation`` adds (T/T_t)(u_k − v_k) to the integrator.
The derivative acts on the measurement, so a reference step gives no kick.
``bumpless_start`` sets the integrator so that the first output equals a given value
(the rig's valves set the muscles to hold the arm before the loop closes).
"""

from __future__ import annotations

import math
from typing import Literal, Self

import numpy as np
from pydantic import ConfigDict, Field, model_validator

from hamlab._jit import inline_jit, jit
from hamlab.control.base import Controller, ControllerSettings, FloatArray, Measurement, ReferenceSample
from hamlab.control.signals import M_THETA, R_ANGLE
from hamlab.params.models import PidParams, RigParams

# Layout of the packed parameters and state.
P_KP, P_KI, P_KD, P_TF, P_UMIN, P_UMAX, P_AW, P_TT, P_SIGN = range(9)
S_INT, S_DER, S_YPREV, S_INIT = range(4)
_AW_CODES = {"none": 0.0, "clamp": 1.0, "back-calculation": 2.0}


@jit
def pid_step(p: FloatArray, s: FloatArray, r: float, y: float, dt: float) -> float:
    """One PID sample; updates the state vector ``s`` in place and returns u."""
    sign = p[P_SIGN]
    e = sign * (r - y)
    if s[S_INIT] == 0.0:
        s[S_YPREV] = y
        s[S_INIT] = 1.0
    d = (p[P_TF] * s[S_DER] - p[P_KD] * sign * (y - s[S_YPREV])) / (p[P_TF] + dt)
    s[S_DER] = d
    s[S_YPREV] = y
    v = p[P_KP] * e + s[S_INT] + d
    u = float(min(max(v, p[P_UMIN]), p[P_UMAX]))
    aw = p[P_AW]
    if aw == 1.0:
        if not ((v >= p[P_UMAX] and e > 0.0) or (v <= p[P_UMIN] and e < 0.0)):
            s[S_INT] += p[P_KI] * dt * e
    elif aw == 2.0:
        s[S_INT] += p[P_KI] * dt * e + dt / p[P_TT] * (u - v)
    else:
        s[S_INT] += p[P_KI] * dt * e
    return u


@inline_jit
def pid_law(p: FloatArray, s: FloatArray, m: FloatArray, ref: FloatArray, t: float, dt: float) -> float:
    """The PID in the loop's uniform signature (angle reference, measured angle)."""
    return pid_step(p, s, ref[R_ANGLE], m[M_THETA], dt)


class PIDSettings(ControllerSettings):
    """A digital PID's settings; the output's unit is the plant's input."""

    kp: float = Field(ge=0.0)
    ki: float = Field(ge=0.0)
    kd: float = Field(ge=0.0)
    sample_period_s: float = Field(gt=0.0, le=1.0)
    derivative_filter_s: float = Field(default=0.01, gt=0.0)
    output_min: float = -math.inf
    output_max: float = math.inf
    anti_windup: Literal["none", "clamp", "back-calculation"] = "clamp"
    tracking_time_s: float = Field(default=0.1, gt=0.0)
    action: Literal["direct", "reverse"] = "direct"
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=True)

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        for name in ("kp", "ki", "kd"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if (
            math.isnan(self.output_min)
            or math.isnan(self.output_max)
            or not self.output_min < self.output_max
        ):
            raise ValueError(f"output_min ({self.output_min}) must be < output_max ({self.output_max})")
        return self


class PID(Controller):
    """Digital PID with output limits, anti-windup, filtered derivative, bumpless start.

    Examples
    --------
    >>> from hamlab.control import PID, Measurement, ReferenceSample
    >>> pid = PID(kp=100.0, ki=0.0, kd=0.0,
    ...           sample_period_s=0.01)
    >>> pid.step(0.0, Measurement(0.0, 0.0), ReferenceSample(0.1))
    10.0
    >>> pid.kp = 50.0  # validated, and used from the next sample on
    >>> pid.step(0.01, Measurement(0.0, 0.0), ReferenceSample(0.1))
    5.0
    """

    name = "pid"
    law_function = pid_law

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        sample_period_s: float,
        *,
        derivative_filter_s: float = 0.01,
        output_min: float = -np.inf,
        output_max: float = np.inf,
        anti_windup: str = "clamp",
        tracking_time_s: float = 0.1,
        action: str = "direct",
        output_unit: str | None = None,
    ) -> None:
        from hamlab.control._settings import build

        settings = build(
            PIDSettings,
            "PID",
            kp=kp,
            ki=ki,
            kd=kd,
            sample_period_s=sample_period_s,
            derivative_filter_s=derivative_filter_s,
            output_min=output_min,
            output_max=output_max,
            anti_windup=anti_windup,
            tracking_time_s=tracking_time_s,
            action=action,
        )
        super().__init__(settings)
        object.__setattr__(self, "output_unit", output_unit)

    def pack(self, settings: PIDSettings) -> FloatArray:
        return np.array(
            [
                settings.kp,
                settings.ki,
                settings.kd,
                settings.derivative_filter_s,
                settings.output_min,
                settings.output_max,
                _AW_CODES[settings.anti_windup],
                settings.tracking_time_s,
                1.0 if settings.action == "direct" else -1.0,
            ]
        )

    def initial_state(self) -> FloatArray:
        return np.zeros(4)

    @classmethod
    def from_params(cls, params: RigParams | PidParams) -> PID:
        p = params.controller.pid if isinstance(params, RigParams) else params
        return cls(
            p.kp_n_per_rad,
            p.ki_n_per_rad_s,
            p.kd_n_s_per_rad,
            p.sample_period_s,
            derivative_filter_s=p.derivative_filter_s,
            output_min=p.output_min_n,
            output_max=p.output_max_n,
            anti_windup=p.anti_windup,
            tracking_time_s=p.tracking_time_s,
            action=p.action,
            output_unit="N",
        )

    @property
    def integral_n(self) -> float:
        """The integrator's current contribution to the output."""
        return float(self._state[S_INT])

    def bumpless_start(self, output: float, measurement: Measurement, reference: ReferenceSample) -> None:
        """Reset so that the next step, at this measurement and reference, outputs ``output``."""
        self.reset()
        sign = self._params[P_SIGN]
        self._state[S_INT] = float(output) - self._params[P_KP] * sign * (
            reference.angle_rad - measurement.theta_rad
        )
        self._state[S_YPREV] = measurement.theta_rad
        self._state[S_INIT] = 1.0
