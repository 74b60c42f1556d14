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

import numpy as np

from hamlab._jit import jit
from hamlab.control.base import (
    KIND_PID,
    Controller,
    FloatArray,
    KernelSpec,
    Measurement,
    ReferenceSample,
)
from hamlab.errors import ConfigError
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


class PID(Controller):
    """Digital PID with output limits, anti-windup, filtered derivative, bumpless start.

    Examples
    --------
    >>> from hamlab.control import PID, Measurement, ReferenceSample
    >>> pid = PID(kp=100.0, ki=0.0, kd=0.0,
    ...           sample_period_s=0.01)
    >>> pid.step(0.0, Measurement(0.0, 0.0), ReferenceSample(0.1))
    10.0
    """

    name = "pid"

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
    ) -> None:
        super().__init__(sample_period_s)
        for field, value in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"PID {field} = {value!r} is invalid: expected a finite number >= 0")
        if not derivative_filter_s > 0:
            raise ConfigError(f"PID derivative_filter_s = {derivative_filter_s!r} must be > 0")
        if not tracking_time_s > 0:
            raise ConfigError(f"PID tracking_time_s = {tracking_time_s!r} must be > 0")
        if not output_min < output_max:
            raise ConfigError(f"PID output_min ({output_min}) must be < output_max ({output_max})")
        if anti_windup not in _AW_CODES:
            raise ConfigError(f"PID anti_windup = {anti_windup!r}: expected one of {', '.join(_AW_CODES)}")
        if action not in ("direct", "reverse"):
            raise ConfigError(f"PID action = {action!r}: expected 'direct' or 'reverse'")
        self.kp, self.ki, self.kd = (
            float(kp),
            float(ki),
            float(kd),
        )
        self.derivative_filter_s = float(derivative_filter_s)
        self.output_min, self.output_max = float(output_min), float(output_max)
        self.anti_windup, self.tracking_time_s, self.action = (
            anti_windup,
            float(tracking_time_s),
            action,
        )
        self._params = np.array(
            [
                self.kp,
                self.ki,
                self.kd,
                self.derivative_filter_s,
                self.output_min,
                self.output_max,
                _AW_CODES[anti_windup],
                self.tracking_time_s,
                1.0 if action == "direct" else -1.0,
            ]
        )
        self._state = np.zeros(4)
        self._t_prev: float | None = None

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
        )

    @property
    def integral_n(self) -> float:
        """The integrator's current contribution to the output."""
        return float(self._state[S_INT])

    def reset(self, *, seed: int | None = None) -> None:
        """Zero the integrator and the derivative filter; forget the last measurement."""
        self._state[:] = 0.0
        self._t_prev = None

    def bumpless_start(self, output: float, measurement: Measurement, reference: ReferenceSample) -> None:
        """Reset so that the next step, at this measurement and reference, outputs ``output``."""
        self.reset()
        sign = self._params[P_SIGN]
        self._state[S_INT] = float(output) - self.kp * sign * (reference.angle_rad - measurement.theta_rad)
        self._state[S_YPREV] = measurement.theta_rad
        self._state[S_INIT] = 1.0

    def step(self, t_s: float, measurement: Measurement, reference: ReferenceSample) -> float:
        """One sample at time ``t_s``; the integration step is the time since the last one."""
        if self._t_prev is None:
            dt = self.sample_period_s
        else:
            dt = t_s - self._t_prev
            if not dt > 0:
                raise ConfigError(
                    f"PID step at t_s = {t_s!r}: time must increase (last step at {self._t_prev!r})"
                )
        self._t_prev = t_s
        return float(pid_step(self._params, self._state, reference.angle_rad, measurement.theta_rad, dt))

    def kernel_spec(self) -> KernelSpec:
        return KernelSpec(KIND_PID, self._params.copy(), self._state.copy(), np.zeros(1))
