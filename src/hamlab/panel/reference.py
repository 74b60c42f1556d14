"""The panel's manual setpoint: a live reference that moves to each new angle smoothly.

A slider dragged from 0° to 40° must not become a 40° step: the runner's tracking check
(10°) would trip at once, and the rig would jerk. :class:`RampedReference` moves from
where it is to the new target along a minimum-jerk profile whose peak rate is at most
``max_rate_rad_per_s``. ``at(t)`` is a pure function of ``t`` and the current segment, a
tuple swapped whole by :meth:`move_to` (readers see the old segment or the new one), so
the loop never waits on the panel.
"""

from __future__ import annotations

import math

import numpy as np

from hamlab.errors import ConfigError
from hamlab.sim.references import FloatArray, LiveReference

#: Peak rate of the minimum-jerk profile is 1.875 Δ/T.
_MJ_PEAK = 1.875


class RampedReference(LiveReference):
    """A live setpoint that ramps (minimum jerk) to each new target; angles in rad."""

    def __init__(
        self,
        angle_rad: float = 0.0,
        *,
        max_rate_rad_per_s: float = math.radians(30.0),
        min_move_s: float = 0.3,
    ) -> None:
        super().__init__(angle_rad)
        if not (math.isfinite(max_rate_rad_per_s) and max_rate_rad_per_s > 0):
            raise ConfigError(f"max_rate_rad_per_s = {max_rate_rad_per_s!r}: expected a rate > 0")
        self.max_rate_rad_per_s = float(max_rate_rad_per_s)
        self.min_move_s = float(min_move_s)
        # (t_start_s, from_rad, to_rad, duration_s)
        self._segment = (0.0, float(angle_rad), float(angle_rad), 0.0)

    @property
    def target_rad(self) -> float:
        return self._segment[2]

    def move_to(self, angle_rad: float, t_now_s: float) -> None:
        """Head for ``angle_rad`` from where the reference is at ``t_now_s`` (session time)."""
        if not math.isfinite(angle_rad):
            raise ConfigError(f"angle {angle_rad!r}: expected a finite number")
        here = float(self.at(t_now_s)[0])
        delta = abs(angle_rad - here)
        duration = max(self.min_move_s, _MJ_PEAK * delta / self.max_rate_rad_per_s) if delta > 0 else 0.0
        self._segment = (float(t_now_s), here, float(angle_rad), duration)

    def set(self, angle_rad: float, rate_rad_per_s: float = 0.0, accel_rad_per_s2: float = 0.0) -> None:
        """Jump to a setpoint at once (LiveReference's contract; the panel uses move_to)."""
        super().set(angle_rad, rate_rad_per_s, accel_rad_per_s2)
        self._segment = (0.0, float(angle_rad), float(angle_rad), 0.0)

    def at(self, t_s: float) -> FloatArray:
        t0, a, b, T = self._segment
        if T <= 0.0 or t_s >= t0 + T:
            return np.array([b, 0.0, 0.0])
        tau = max(0.0, (t_s - t0) / T)
        d = b - a
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / T
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / T**2
        return np.array([a + d * s, d * ds, d * dds])

    def evaluate(self, t_s: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.array([self.at(float(x)) for x in t.ravel()]).reshape((*t.shape, 3))
        return out[..., 0], out[..., 1], out[..., 2]

    def describe(self) -> str:
        return f"manual setpoint (ramped, ≤ {math.degrees(self.max_rate_rad_per_s):g}°/s)"
