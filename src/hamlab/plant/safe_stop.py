"""The safe stop: what each plant's input does after a trip, designed per plant.

A trip does not end the plant's motion: the arm keeps its momentum, the lines their oil.
What the input does next is a design decision per plant, argued after IEC 60204-1's stop
categories (0: remove power at once; 1: a controlled stop, then remove power; 2: a
controlled stop, power kept):

* **The thesis elbow** (input U, a force difference in N): there is no power to remove,
  and "hold the last U" is unsafe (a U computed from a spike, or a PID's U at a trip,
  drives the arm to an end stop: 44-46° measured). Its stop is *category 2, hold*: the
  U that balances gravity and the muscles' stiffness at the last *trusted* angle (a
  reading that passed the checks and was confirmed by the next one that passed: a spike
  shows only when the reading jumps back, so the reading before the trip is not
  trusted yet), clamped
  5° inside the angle limits; at the first sample, with nothing
  trusted yet, the mid angle. The muscles' stiffness makes that equilibrium stable.
* **The rig twin, voltage input** (the actuator's driver): 0 V stops the rod at once and
  the worm gear holds it, but an arm moving at 35°/s then squeezes its closed line (2.15
  MPa measured, above the 2.0 MPa rating). Its stop is *category 1, pressure-aware*:
  for :data:`L_STOP_S` the rod acts as a damper on the lines' pressure difference (it
  gives way to a rising pressure, so the arm's kinetic energy is not stored in the oil
  column), and at any time a line above :data:`L_RELIEF_PA` is relieved by moving the
  rod; otherwise the command is 0 V (power removed). Between the damper and the relief,
  no line's pressure is raised by the stop itself.
* **The rig twin, position input** (a rod target): hold the rod where it is measured at
  the trip (a servo that holds its position), relieving a line above the relief pressure
  by moving the target.

The stop's parameters sit in the interlocks' limits vector and its state in their state
vector, at the fixed slots below, so that every loop (the plain loop, the compiled fast
path, the rig runner and the simulated rig's own board) calls one function per plant:
``parts.safe_stop(p, lim, ist, meas, dt)`` (each plant's ``*_dynamics`` module).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import inline_jit

FloatArray = npt.NDArray[np.float64]

#: Slots of the interlocks' limits vector (after its own 18).
L_STOP_S = 18  # the controlled phase of a category-1 stop (s)
L_RELIEF_PA = 19  # a line above this pressure is relieved by the stop (Pa)
L_STOP_KD = 20  # the damper's gain: command per (Pa/s) of pressure-difference rate
L_STOP_KR = 21  # the relief's gain: command per Pa above the relief pressure
L_HOLD_LO = 22  # a held angle is clamped to [L_HOLD_LO, L_HOLD_HI] (rad): 5° inside the limits
L_HOLD_HI = 23
L_STOP_UMIN = 24  # the input's range
L_STOP_UMAX = 25
L_STOP_MODE = 26  # STOP_PLANT (the plant's own stop), STOP_ZERO or STOP_HOLD_LAST (a preset's choice)
N_STOP_LIMITS = 9
STOP_PLANT, STOP_ZERO, STOP_HOLD_LAST, STOP_HOLD_ROD = 0.0, 1.0, 2.0, 3.0

#: Slots of the interlocks' state vector (after its own 9).
I_STOP_T = 9  # time since the stop began (s)
I_STOP_HOLD = 10  # the held command (NaN until chosen)
I_STOP_DP = 11  # the last pressure difference p_b − p_t (Pa; NaN at the start)
I_STOP_RATE = 12  # its filtered rate (Pa/s)
I_TRUST_TH = 13  # the last trusted angle (rad; NaN before the first)
I_TRUST_PENDING = 14  # the last reading that passed, not yet confirmed by the next one
N_STOP_STATE = 6

#: The stop's pressure-rate filter (s): a transducer's noise is not passed to the rod.
RATE_FILTER_S = 0.005
#: Defaults (argued in the module docstring and measured in tests/test_safe_stop.py).
STOP_S = 0.5
RELIEF_FRACTION = 0.8  # of the line rating
STOP_KD_V_PER_PA_S = 2.0e-6
STOP_KR_V_PER_PA = 5.0e-5
STOP_MARGIN_RAD = math.radians(5.0)

#: Each plant's stop, in words (a run's start says it).
CATEGORY = {
    "thesis": "category 2 (hold): the U that holds the arm at its last trusted angle",
    "twin-voltage": (
        "category 1 (pressure-aware): the rod damps the lines' pressure for 0.5 s and relieves "
        "any line above 80 % of its rating, then 0 V (the worm gear holds)"
    ),
    "twin-position": "category 2 (hold): the rod held where it was at the trip, lines relieved",
}


@inline_jit
def begin(lim: FloatArray, ist: FloatArray, dt: float) -> bool:
    """Advance the stop's clock; True at its first sample."""
    first = ist[I_STOP_T] != ist[I_STOP_T]
    ist[I_STOP_T] = 0.0 if first else ist[I_STOP_T] + dt
    return bool(first)


@inline_jit
def clip_input(lim: FloatArray, u: float) -> float:
    return float(min(max(u, lim[L_STOP_UMIN]), lim[L_STOP_UMAX]))


@inline_jit
def preset_choice(lim: FloatArray, ist: FloatArray, u_prev: float, have_prev: float) -> float:
    """A preset's explicit ``safe_state`` ("zero" or "hold-last"), or NaN for the plant's own."""
    mode = lim[L_STOP_MODE]
    if mode == STOP_ZERO:
        return clip_input(lim, 0.0)
    if mode == STOP_HOLD_LAST:
        return float(u_prev) if have_prev != 0.0 else clip_input(lim, 0.0)
    return math.nan


@inline_jit
def pressure_terms(lim: FloatArray, ist: FloatArray, pb: float, pt: float, dt: float) -> tuple[float, float]:
    """(damper, relief) commands from the measured line pressures: the damper gives way to a
    rising pressure difference during the controlled phase; the relief lowers a line above
    the relief pressure at any time. Unmeasured pressures (NaN) give 0."""
    damper = 0.0
    relief = 0.0
    if pb == pb and pt == pt:
        d = pb - pt
        prev = ist[I_STOP_DP]
        if prev == prev and dt > 0.0:
            raw = (d - prev) / dt
            ist[I_STOP_RATE] += (raw - ist[I_STOP_RATE]) * min(1.0, dt / RATE_FILTER_S)
        ist[I_STOP_DP] = d
        if ist[I_STOP_T] < lim[L_STOP_S]:
            damper = -lim[L_STOP_KD] * ist[I_STOP_RATE]
        relief = -lim[L_STOP_KR] * max(0.0, pb - lim[L_RELIEF_PA]) + lim[L_STOP_KR] * max(
            0.0, pt - lim[L_RELIEF_PA]
        )
    return damper, relief
