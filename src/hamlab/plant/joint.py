"""The elbow joint's pieces shared by every plant: gravity and the end stops.

Gravity: −W sin(π/4 + θ), with W = (M_l L + M_f L/2) g of eq. (3.12), θ about the 45°
mid position. End stops: a stiff one-sided Kelvin–Voigt contact that acts only past a
limit and only pushes the joint back, so forces stay finite and the state is never
clipped (``[joint.stop]`` in the thesis preset).
"""

from __future__ import annotations

import math

from hamlab._jit import jit

_SQRT_HALF = math.sqrt(0.5)


@jit
def gravity_torque_n_m(sin_theta: float, cos_theta: float, peak_torque_n_m: float) -> float:
    """−W sin(π/4 + θ), written as −W (sin θ + cos θ)/√2 from sin θ and cos θ (which the
    callers have already computed)."""
    return -peak_torque_n_m * _SQRT_HALF * (sin_theta + cos_theta)


@jit
def stop_torque_n_m(
    theta: float, omega: float, theta_min: float, theta_max: float, stiffness: float, damping: float
) -> float:
    """Torque of the end stops: one-sided spring-damper, only ever pushing back."""
    if theta > theta_max:
        return min(0.0, -stiffness * (theta - theta_max) - damping * omega)
    if theta < theta_min:
        return max(0.0, -stiffness * (theta - theta_min) - damping * omega)
    return 0.0
