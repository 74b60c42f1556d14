"""Interlocks: pure per-sample safety checks, the same in every loop.

Two checks per sample, around the controller: :func:`check_measurement` (before the law:
non-finite readings of the signals the controller needs, the joint angle, the line
pressures, the rod inside its stroke, the actuator's force from the measured pressures)
and :func:`command_out` (after the law: a non-finite command, the command's rate, the
actuator's duty-cycle budget). The first failure latches a trip: from then on the
controller is no longer called and the command is the safe one (see
:class:`~hamlab.params.models.SafetyParams`). Both are numba functions on a limits vector
and a state vector; :class:`Interlocks` is the object the plain loop and the rig hold,
and turns the latched state into a :class:`TripEvent`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from hamlab._jit import jit
from hamlab.control.signals import M_OMEGA, M_PB, M_PT, M_ROD, M_THETA, SIGNAL_NAMES
from hamlab.hydraulics.actuator import duty_budget_update
from hamlab.params.models import RigParams, SafetyParams

FloatArray = npt.NDArray[np.float64]

# Limits vector.
(
    L_THMIN,
    L_THMAX,
    L_PMAX,
    L_ROD_LO,
    L_ROD_HI,
    L_FMAX,
    L_FORCE_PER_PA,
    L_RATE,
    L_UMIN,
    L_UMAX,
    L_NEED_OMEGA,
    L_NEED_ROD,
    L_DUTY_CAP,
    L_DUTY_CYCLE,
    L_DUTY_THRESHOLD,
    L_SAFE_MODE,
    L_ENABLED,
) = range(17)
N_LIMITS = 17
# State vector.
I_TRIPPED, I_CODE, I_T, I_VALUE, I_LIMIT, I_UPREV, I_HAVE_UPREV, I_DUTY, I_SAFE = range(9)
N_ISTATE = 9
SAFE_ZERO, SAFE_HOLD_LAST, SAFE_HOLD_ROD = 0.0, 1.0, 2.0

# Trip reasons (codes stored in the state).
TRIP_NONE = 0
(
    TRIP_NONFINITE_ANGLE,
    TRIP_NONFINITE_VELOCITY,
    TRIP_NONFINITE_ROD,
    TRIP_ANGLE_LOW,
    TRIP_ANGLE_HIGH,
    TRIP_PRESSURE_BICEPS,
    TRIP_PRESSURE_TRICEPS,
    TRIP_ROD,
    TRIP_FORCE,
    TRIP_NONFINITE_COMMAND,
    TRIP_COMMAND_RATE,
    TRIP_DUTY,
    TRIP_EXTERNAL,
) = range(1, 14)
#: code -> (reason, signal name or "", unit).
REASONS: dict[int, tuple[str, str, str]] = {
    TRIP_NONFINITE_ANGLE: ("angle reading is not a finite number", "theta_rad", "rad"),
    TRIP_NONFINITE_VELOCITY: ("velocity estimate is not a finite number", "omega_rad_per_s", "rad/s"),
    TRIP_NONFINITE_ROD: ("rod position reading is not a finite number", "rod_position_m", "m"),
    TRIP_ANGLE_LOW: ("joint angle below its limit", "theta_rad", "rad"),
    TRIP_ANGLE_HIGH: ("joint angle above its limit", "theta_rad", "rad"),
    TRIP_PRESSURE_BICEPS: ("biceps line pressure above its rating", "biceps_pressure_pa", "Pa"),
    TRIP_PRESSURE_TRICEPS: ("triceps line pressure above its rating", "triceps_pressure_pa", "Pa"),
    TRIP_ROD: ("rod position outside its stroke", "rod_position_m", "m"),
    TRIP_FORCE: ("actuator force above its holding force", "actuator_force_n", "N"),
    TRIP_NONFINITE_COMMAND: ("controller command is not a finite number", "command", ""),
    TRIP_COMMAND_RATE: ("command changes faster than its rate limit", "command_rate", "ranges/s"),
    TRIP_DUTY: ("actuator duty-cycle budget exhausted", "duty_budget_s", "s"),
    TRIP_EXTERNAL: ("stopped from outside the loop (e-stop)", "", ""),
}


@jit
def _trip(st: FloatArray, code: int, t: float, value: float, limit: float) -> int:
    st[I_TRIPPED] = 1.0
    st[I_CODE] = code
    st[I_T] = t
    st[I_VALUE] = value
    st[I_LIMIT] = limit
    return code


@jit
def check_measurement(lim: FloatArray, st: FloatArray, m: FloatArray, t: float) -> int:
    """Checks before the law; returns the latched trip code (0: run the controller)."""
    if st[I_TRIPPED] != 0.0:
        return int(st[I_CODE])
    th: float = m[M_THETA]
    if not math.isfinite(th):
        return _trip(st, TRIP_NONFINITE_ANGLE, t, th, 0.0)
    if lim[L_NEED_OMEGA] != 0.0 and not math.isfinite(m[M_OMEGA]):
        return _trip(st, TRIP_NONFINITE_VELOCITY, t, m[M_OMEGA], 0.0)
    if lim[L_NEED_ROD] != 0.0 and not math.isfinite(m[M_ROD]):
        return _trip(st, TRIP_NONFINITE_ROD, t, m[M_ROD], 0.0)
    if lim[L_ENABLED] == 0.0:
        return 0
    if th < lim[L_THMIN]:
        return _trip(st, TRIP_ANGLE_LOW, t, th, lim[L_THMIN])
    if th > lim[L_THMAX]:
        return _trip(st, TRIP_ANGLE_HIGH, t, th, lim[L_THMAX])
    pb = m[M_PB]
    pt = m[M_PT]
    if pb > lim[L_PMAX]:  # NaN (not measured) compares false: skipped
        return _trip(st, TRIP_PRESSURE_BICEPS, t, pb, lim[L_PMAX])
    if pt > lim[L_PMAX]:
        return _trip(st, TRIP_PRESSURE_TRICEPS, t, pt, lim[L_PMAX])
    rod = m[M_ROD]
    if rod < lim[L_ROD_LO] or rod > lim[L_ROD_HI]:
        return _trip(st, TRIP_ROD, t, rod, lim[L_ROD_LO] if rod < lim[L_ROD_LO] else lim[L_ROD_HI])
    f = lim[L_FORCE_PER_PA] * (pb - pt)
    if abs(f) > lim[L_FMAX]:
        return _trip(st, TRIP_FORCE, t, f, lim[L_FMAX])
    return 0


@jit
def command_out(lim: FloatArray, st: FloatArray, u: float, m: FloatArray, t: float, dt: float) -> float:
    """Checks after the law; returns the command to write (clipped to the output range):
    the controller's, or the safe one once tripped."""
    if st[I_TRIPPED] == 0.0:
        if not math.isfinite(u):
            _trip(st, TRIP_NONFINITE_COMMAND, t, u, 0.0)
        else:
            ua = min(max(u, lim[L_UMIN]), lim[L_UMAX])
            if lim[L_ENABLED] != 0.0 and st[I_HAVE_UPREV] != 0.0:
                rate = abs(ua - st[I_UPREV]) / dt / (lim[L_UMAX] - lim[L_UMIN])
                if rate > lim[L_RATE]:
                    _trip(st, TRIP_COMMAND_RATE, t, rate, lim[L_RATE])
            if lim[L_ENABLED] != 0.0 and lim[L_DUTY_CAP] > 0.0 and st[I_DUTY] < 0.0:
                _trip(st, TRIP_DUTY, t, st[I_DUTY], 0.0)
    if st[I_TRIPPED] != 0.0:
        if st[I_SAFE] != st[I_SAFE]:  # NaN: the safe command is not chosen yet
            mode = lim[L_SAFE_MODE]
            if mode == SAFE_HOLD_LAST and st[I_HAVE_UPREV] != 0.0:
                st[I_SAFE] = st[I_UPREV]
            elif mode == SAFE_HOLD_ROD and math.isfinite(m[M_ROD]):
                st[I_SAFE] = m[M_ROD]
            else:
                st[I_SAFE] = min(max(0.0, lim[L_UMIN]), lim[L_UMAX])
        ua = st[I_SAFE]
    else:
        ua = min(max(u, lim[L_UMIN]), lim[L_UMAX])
    if lim[L_DUTY_CAP] > 0.0:
        running = abs(ua) > lim[L_DUTY_THRESHOLD] and st[I_TRIPPED] == 0.0
        st[I_DUTY] = duty_budget_update(st[I_DUTY], running, dt, lim[L_DUTY_CYCLE], lim[L_DUTY_CAP])
    st[I_UPREV] = ua
    st[I_HAVE_UPREV] = 1.0
    return float(ua)


@dataclass(frozen=True)
class TripEvent:
    """A safety trip: when, why, the offending value and limit, what was commanded after."""

    t_s: float
    code: int
    reason: str
    signal: str
    value: float
    limit: float
    unit: str
    command_after: float

    def message(self) -> str:
        if self.code == TRIP_EXTERNAL:
            return f"t = {self.t_s:.3f} s: {self.reason}; command set to {self.command_after:.4g}"
        return (
            f"t = {self.t_s:.3f} s: {self.reason} ({self.signal} = {self.value:.6g} {self.unit}, "
            f"limit {self.limit:.6g}); command set to {self.command_after:.4g}"
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def pack_limits(
    safety: SafetyParams,
    *,
    input_limits: tuple[float, float],
    requires: tuple[str, ...],
    plant_kind: str,
    params: RigParams | None = None,
    enabled: bool = True,
) -> FloatArray:
    """The limits vector for one run (the plant decides what an actuator and its safe state are)."""
    lim = np.zeros(N_LIMITS)
    lim[L_THMIN], lim[L_THMAX] = safety.angle_min_rad, safety.angle_max_rad
    lim[L_PMAX] = safety.max_line_pressure_pa
    lim[L_ROD_LO], lim[L_ROD_HI] = -np.inf, np.inf
    lim[L_FMAX] = safety.max_actuator_force_n
    lim[L_RATE] = safety.max_command_rate_per_s
    lim[L_UMIN], lim[L_UMAX] = input_limits
    lim[L_NEED_OMEGA] = 1.0 if "omega_rad_per_s" in requires else 0.0
    lim[L_NEED_ROD] = 1.0 if "rod_position_m" in requires else 0.0
    lim[L_ENABLED] = 1.0 if enabled else 0.0
    mode = {"zero": SAFE_ZERO, "hold-last": SAFE_HOLD_LAST}.get(safety.safe_state, SAFE_HOLD_LAST)
    if plant_kind == "twin" and params is not None:
        act, cyl = params.twin.actuator, params.twin.cylinder
        lim[L_ROD_LO] = -safety.rod_tolerance_m
        lim[L_ROD_HI] = act.stroke_m + safety.rod_tolerance_m
        lim[L_FORCE_PER_PA] = params.twin.rocker.ratio * cyl.area_m2
        if safety.duty_budget:
            lim[L_DUTY_CAP] = act.duty_budget_s
            lim[L_DUTY_CYCLE] = act.duty_cycle
            # Running: a command above 1 % of its range moves the rod (voltage mode only).
            lim[L_DUTY_THRESHOLD] = 0.01 * max(abs(input_limits[0]), abs(input_limits[1]))
        if safety.safe_state == "plant-default":
            mode = SAFE_ZERO if act.input_mode == "voltage" else SAFE_HOLD_ROD
        if act.input_mode == "position":
            lim[L_DUTY_CAP] = 0.0  # a rod target is not a motor command
    lim[L_SAFE_MODE] = mode
    return lim


def initial_state(lim: FloatArray) -> FloatArray:
    st = np.zeros(N_ISTATE)
    st[I_DUTY] = lim[L_DUTY_CAP]
    st[I_SAFE] = np.nan
    return st


class Interlocks:
    """The interlocks of one run: limits, latched state, and the trip as an event."""

    def __init__(self, limits: FloatArray) -> None:
        self.limits = np.ascontiguousarray(limits, dtype=np.float64)
        self.state = initial_state(self.limits)

    @classmethod
    def for_run(
        cls,
        safety: SafetyParams,
        *,
        input_limits: tuple[float, float],
        requires: tuple[str, ...],
        plant_kind: str,
        params: RigParams | None = None,
        enabled: bool = True,
    ) -> Interlocks:
        return cls(
            pack_limits(
                safety,
                input_limits=input_limits,
                requires=requires,
                plant_kind=plant_kind,
                params=params,
                enabled=enabled,
            )
        )

    def reset(self) -> None:
        self.state = initial_state(self.limits)

    @property
    def tripped(self) -> bool:
        return bool(self.state[I_TRIPPED] != 0.0)

    def check_measurement(self, measurement: FloatArray, t_s: float) -> int:
        return int(check_measurement(self.limits, self.state, measurement, float(t_s)))

    def command_out(self, command: float, measurement: FloatArray, t_s: float, dt_s: float) -> float:
        return float(
            command_out(self.limits, self.state, float(command), measurement, float(t_s), float(dt_s))
        )

    def trip_external(self, t_s: float) -> None:
        """Latch a trip from outside the loop (an e-stop); the next sample is safe."""
        if not self.tripped:
            _trip(self.state, TRIP_EXTERNAL, float(t_s), math.nan, math.nan)

    def event(self) -> TripEvent | None:
        """The latched trip as an event, or None."""
        return event_from_state(self.state)


def event_from_state(st: FloatArray) -> TripEvent | None:
    if st[I_TRIPPED] == 0.0:
        return None
    code = int(st[I_CODE])
    reason, signal, unit = REASONS[code]
    return TripEvent(
        t_s=float(st[I_T]),
        code=code,
        reason=reason,
        signal=signal,
        value=float(st[I_VALUE]),
        limit=float(st[I_LIMIT]),
        unit=unit,
        command_after=float(st[I_SAFE]),
    )


__all__ = ["REASONS", "SIGNAL_NAMES", "Interlocks", "TripEvent"]
