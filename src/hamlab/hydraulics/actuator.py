"""The 12 V worm-gear linear actuator and the cylinders' seals.

Speed: a DC motor's torque-speed line, v = v0 (command − F_opp / F_dyn) in the commanded
direction, where the command is the voltage fraction (or, in position mode, the driver's
proportional loop, saturated at full speed) and F_opp the load that resists the motion.
A load aiding the motion does not speed it up and cannot back-drive the worm gear, so
the speed never reverses under load: it stalls at zero.
"""

from __future__ import annotations

import math

from hamlab._jit import jit


@jit
def actuator_speed_command(
    demand: float, load_force_n: float, no_load_speed: float, dynamic_force_n: float
) -> float:
    """Rod speed the motor drives towards, from ``demand`` in [−1, 1] of full speed.

    ``load_force_n`` is the force the rod must push with (positive when it pushes out).
    """
    d = min(max(demand, -1.0), 1.0)
    if d == 0.0:
        return 0.0
    direction = 1.0 if d > 0.0 else -1.0
    opposing = max(direction * load_force_n, 0.0)
    frac = max(abs(d) - opposing / dynamic_force_n, 0.0)
    return direction * frac * no_load_speed


@jit
def seal_friction_n(
    piston_speed: float, coulomb_n: float, viscous_n_s_per_m: float, smoothing: float
) -> float:
    """Seal friction opposing the piston: Coulomb (tanh-smoothed) plus viscous."""
    return coulomb_n * math.tanh(piston_speed / smoothing) + viscous_n_s_per_m * piston_speed


@jit
def duty_budget_update(
    remaining_s: float, running: bool, dt_s: float, duty_cycle: float, capacity_s: float
) -> float:
    """One step of the thermal budget: drain 1 s/s running, refill d/(1−d) s/s at rest."""
    if running:
        return remaining_s - dt_s
    if duty_cycle >= 1.0:
        return remaining_s
    return min(remaining_s + duty_cycle / (1.0 - duty_cycle) * dt_s, capacity_s)
