"""A closed oil line: cylinder chamber, tubing and muscle holding a fixed mass of oil.

The line is quasi-static: one uniform pressure. Its hydraulic time constant (Hagen–
Poiseuille resistance of the tubing times the line's compliance) is about 0.1 ms, four
orders of magnitude faster than the joint, so pressure differences along the tube are
left to the muscles' damper C. What the line holds:

* oil of bulk modulus β_o, whose volume at gauge pressure p is V_oil0 · exp(−p/β_o), so
  that the oil's mass ρ V is conserved with ρ ∝ exp(p/β_o);
* entrained air, isothermal: V_air(p) = V_air0 · p_atm / (p + p_atm);
* a tube that swells: V_tube(p) = V_tube0 · (1 + p/β_tube), β_tube = E t / D.

The container (cylinder chamber + tube + muscle) must hold exactly the oil and the air::

    V_motion + V_tube0 p / β_tube = V_oil0 e^(−p/β_o) + V_air(p)

where V_motion = V_cylinder + V_tube0 + V_muscle is set by the piston and the joint. Its
time derivative is the pressure ODE ṗ = −V̇_motion / C(p), with the line compliance
C = ∂(volume the fluid takes)/∂p. :func:`oil_volume_at_zero_gauge_m3` is the invariant
(proportional to the oil's mass) that the tests check stays constant.
"""

from __future__ import annotations

import math

from hamlab._jit import jit

#: Absolute pressure is kept above this fraction of atmospheric in the formulas: a line
#: relieved that far is cavitating, and the air term has already made it very soft.
_MIN_ABS_FRACTION = 1e-3


@jit
def _abs_pressure(p_pa: float, p_atm_pa: float) -> float:
    return max(p_pa + p_atm_pa, _MIN_ABS_FRACTION * p_atm_pa)


@jit
def air_volume_m3(p_pa: float, v_air0_m3: float, p_atm_pa: float) -> float:
    """Isothermal entrained air: V_air0 p_atm / (p + p_atm)."""
    return v_air0_m3 * p_atm_pa / _abs_pressure(p_pa, p_atm_pa)


@jit
def _oil_volume_m3(
    p_pa: float, v_motion_m3: float, v_tube0_m3: float, beta_tube_pa: float, v_air: float
) -> float:
    """The oil the container holds at p: container (tube swollen) less the air."""
    return v_motion_m3 + v_tube0_m3 * p_pa / beta_tube_pa - v_air


@jit
def oil_volume_at_zero_gauge_m3(
    p_pa: float,
    v_motion_m3: float,
    v_tube0_m3: float,
    beta_tube_pa: float,
    beta_oil_pa: float,
    v_air0_m3: float,
    p_atm_pa: float,
) -> float:
    """V_oil0 = V_oil(p) e^(p/β_o): the line's oil mass, as a volume at zero gauge."""
    v_oil = _oil_volume_m3(
        p_pa, v_motion_m3, v_tube0_m3, beta_tube_pa, air_volume_m3(p_pa, v_air0_m3, p_atm_pa)
    )
    return v_oil * math.exp(p_pa / beta_oil_pa)


@jit
def line_compliance_m3_per_pa(
    p_pa: float,
    v_motion_m3: float,
    v_tube0_m3: float,
    beta_tube_pa: float,
    beta_oil_pa: float,
    v_air0_m3: float,
    p_atm_pa: float,
) -> float:
    """C(p) = V_tube0/β_tube + V_oil(p)/β_o + V_air0 p_atm/(p + p_atm)² (m³/Pa)."""
    pa = _abs_pressure(p_pa, p_atm_pa)
    v_air = v_air0_m3 * p_atm_pa / pa
    v_oil = _oil_volume_m3(p_pa, v_motion_m3, v_tube0_m3, beta_tube_pa, v_air)
    return v_tube0_m3 / beta_tube_pa + v_oil / beta_oil_pa + v_air0_m3 * p_atm_pa / (pa * pa)


@jit
def line_pressure_pa(
    v_motion_m3: float,
    v_oil0_m3: float,
    v_tube0_m3: float,
    beta_tube_pa: float,
    beta_oil_pa: float,
    v_air0_m3: float,
    p_atm_pa: float,
    p_guess_pa: float,
) -> float:
    """The gauge pressure at which the line holds its oil in the volume ``v_motion_m3``.

    Newton's method on g(p) = container − fluid, which is increasing and concave, from
    ``p_guess_pa``; steps are kept above cavitation. Converges in a few iterations from
    a warm start.
    """
    p = max(p_guess_pa, -0.99 * p_atm_pa)
    for _ in range(50):
        pa = _abs_pressure(p, p_atm_pa)
        e = math.exp(-p / beta_oil_pa)
        g = v_motion_m3 + v_tube0_m3 * p / beta_tube_pa - v_oil0_m3 * e - v_air0_m3 * p_atm_pa / pa
        dg = v_tube0_m3 / beta_tube_pa + v_oil0_m3 * e / beta_oil_pa + v_air0_m3 * p_atm_pa / (pa * pa)
        step = g / dg
        p_new = p - step
        if p_new < -0.999 * p_atm_pa:
            p_new = 0.5 * (p - 0.999 * p_atm_pa)
        if abs(p_new - p) < 1e-3:
            return p_new
        p = p_new
    return p
