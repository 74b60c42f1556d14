"""The rig twin's equations: actuator → rocking arm → cylinders → oil lines → muscles → joint.

State y = (θ, θ̇, x_a, v_a, p_b, p_t): joint angle and rate, actuator rod position (from
fully retracted) and speed, biceps- and triceps-line gauge pressures. Input: the driver
voltage (``input_mode = "voltage"``) or the rod position target (``"position"``).

* Rocking arm: pushing the rod by Δx moves the biceps piston in (compressing) and the
  triceps piston out by s = ratio · (x_a − x_mid).
* Lines: quasi-static, ṗ = −V̇_motion / C(p) (:mod:`hamlab.hydraulics.line`).
* Muscles: contraction from the mid position x_b = r sin θ = −x_t, length
  L = L_mid ∓ r sin θ; contractile force from the line pressure by the static law,
  F = p (π D0²/4)[3(1 − kε)²/tan²α0 − 1/sin²α0] ≥ 0 (k = 1: Chou–Hannaford, equal to
  −p dV/dL of the same braid volume the line sees); passive −C(ẋ)ẋ − K(x)x per muscle,
  with inflation coefficients while that muscle contracts, deflation while it extends.
* Joint: I θ̈ = −W sin(π/4 + θ) + (F_b − F_t) r cos θ + τ_stop, as (3.5).
* Actuator: rod speed lags the motor's command (:func:`actuator_speed_command`) by the
  motor time constant; limit switches stop it at both ends of its stroke.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import jit
from hamlab.hydraulics.actuator import actuator_speed_command, seal_friction_n
from hamlab.hydraulics.line import (
    line_compliance_m3_per_pa,
    line_pressure_pa,
    oil_volume_at_zero_gauge_m3,
)
from hamlab.muscle.geometry import Braid
from hamlab.params.models import RigParams
from hamlab.plant import thesis

FloatArray = npt.NDArray[np.float64]

(
    I_I,
    I_W,
    I_R,
    I_TMIN,
    I_TMAX,
    I_KSTOP,
    I_CSTOP,
    I_KI0,
    I_KI1,
    I_KI2,
    I_KD0,
    I_KD1,
    I_KD2,
    I_CI0,
    I_CI1,
    I_CI2,
    I_CD0,
    I_CD1,
    I_CD2,
    I_AM,
    I_LA,
    I_LB,
    I_LK,
    I_L0,
    I_LMID,
    I_B2,
    I_4PIN2,
    I_VWALL,
    I_ACYL,
    I_RATIO,
    I_XMID,
    I_STROKE,
    I_V0,
    I_FDYN,
    I_TAU,
    I_MODE,
    I_KPOS,
    I_VSUP,
    I_FC,
    I_CV,
    I_VS,
    I_VCYLMID,
    I_VTUBE,
    I_BETAT,
    I_BETAO,
    I_VAIR0,
    I_PATM,
    I_VOIL0B,
    I_VOIL0T,
    I_PMAX,
    I_FSTATIC,
) = range(51)
N_TWIN_PACKED = 51
N_TWIN_STATES = 6
_SQRT_HALF = math.sqrt(0.5)


# -- pure per-component pieces ------------------------------------------------------------


@jit
def force_per_pa_m2(eps: float, p: FloatArray) -> float:
    """Contractile force per pascal at contraction ε (the static law), never negative."""
    k_eps = 1.0 - p[I_LK] * eps
    return float(max(p[I_AM] * (p[I_LA] * k_eps * k_eps - p[I_LB]), 0.0))


@jit
def muscle_oil_volume_m3(length_m: float, p: FloatArray) -> float:
    """Oil inside one muscle: the braid's volume (b² L − L³)/(4πn²) less the rubber wall."""
    return float((p[I_B2] * length_m - length_m**3) / p[I_4PIN2] - p[I_VWALL])


@jit
def muscle_dvdl_m2(length_m: float, p: FloatArray) -> float:
    """dV/dL = (b² − 3L²)/(4πn²) of the braid (negative: shortening swallows oil)."""
    return float((p[I_B2] - 3.0 * length_m * length_m) / p[I_4PIN2])


@jit
def _motion_volumes_at(xm: float, x_a: float, p: FloatArray) -> tuple[float, float]:
    s = p[I_RATIO] * (x_a - p[I_XMID])
    vb = p[I_VCYLMID] - p[I_ACYL] * s + p[I_VTUBE] + muscle_oil_volume_m3(p[I_LMID] - xm, p)
    vt = p[I_VCYLMID] + p[I_ACYL] * s + p[I_VTUBE] + muscle_oil_volume_m3(p[I_LMID] + xm, p)
    return vb, vt


@jit
def motion_volumes_m3(theta: float, x_a: float, p: FloatArray) -> tuple[float, float]:
    """V_motion of the biceps and triceps lines: cylinder chamber + tube + muscle."""
    return _motion_volumes_at(p[I_R] * math.sin(theta), x_a, p)


@jit
def _contractile_at(xm: float, p_b: float, p_t: float, p: FloatArray) -> tuple[float, float]:
    lb = p[I_LMID] - xm
    lt = p[I_LMID] + xm
    fb = max(p_b, 0.0) * force_per_pa_m2((p[I_L0] - lb) / p[I_L0], p)
    ft = max(p_t, 0.0) * force_per_pa_m2((p[I_L0] - lt) / p[I_L0], p)
    return fb, ft


@jit
def contractile_forces_n(theta: float, p_b: float, p_t: float, p: FloatArray) -> tuple[float, float]:
    """(F_cb, F_ct): the muscles' contractile forces from their line pressures."""
    return _contractile_at(p[I_R] * math.sin(theta), p_b, p_t, p)


@jit
def passive_force_n(x: float, v: float, p: FloatArray) -> float:
    """−C(v) v − K(x) x of one muscle, inflation coefficients while it contracts (v > 0)."""
    if v > 0.0:
        k = p[I_KI0] + x * (p[I_KI1] + x * p[I_KI2])
        c = p[I_CI0] + v * (p[I_CI1] + v * p[I_CI2])
    else:
        k = p[I_KD0] + x * (p[I_KD1] + x * p[I_KD2])
        c = p[I_CD0] + v * (p[I_CD1] + v * p[I_CD2])
    return float(-c * v - k * x)


@jit
def actuator_force_n(p_b: float, p_t: float, v_a: float, p: FloatArray) -> float:
    """Force the rod must push with: the pressure difference on the pistons plus seals."""
    sdot = p[I_RATIO] * v_a
    f_seal = seal_friction_n(sdot, p[I_FC], p[I_CV], p[I_VS])
    return float(p[I_RATIO] * (p[I_ACYL] * (p_b - p_t) + 2.0 * f_seal))


@jit
def twin_rates(y: FloatArray, u: float, p: FloatArray, dy: FloatArray) -> None:
    """dy/dt of the twin into ``dy`` (pure: depends only on y, u and p)."""
    th, w, xa, va, pb, pt = y[0], y[1], y[2], y[3], y[4], y[5]
    s_th = math.sin(th)
    c_th = math.cos(th)
    r = p[I_R]
    xm = r * s_th
    vm = r * c_th * w
    fcb, fct = _contractile_at(xm, pb, pt, p)
    fb = fcb + passive_force_n(xm, vm, p)
    ft = fct + passive_force_n(-xm, -vm, p)
    torque = -p[I_W] * _SQRT_HALF * (s_th + c_th) + (fb - ft) * r * c_th
    if th > p[I_TMAX]:
        torque += min(0.0, -p[I_KSTOP] * (th - p[I_TMAX]) - p[I_CSTOP] * w)
    elif th < p[I_TMIN]:
        torque += max(0.0, -p[I_KSTOP] * (th - p[I_TMIN]) - p[I_CSTOP] * w)
    # actuator: demand as a fraction of full speed, then the motor's speed-force line
    demand = u / p[I_VSUP] if p[I_MODE] == 0.0 else p[I_KPOS] * (u - xa) / p[I_V0]
    v_cmd = actuator_speed_command(demand, actuator_force_n(pb, pt, va, p), p[I_V0], p[I_FDYN])
    if (xa >= p[I_STROKE] and v_cmd > 0.0) or (xa <= 0.0 and v_cmd < 0.0):
        v_cmd = 0.0  # limit switches cut the motor at the ends of the stroke
    dxa = va
    if (xa >= p[I_STROKE] and va > 0.0) or (xa <= 0.0 and va < 0.0):
        dxa = 0.0  # the rod is at its end: it does not move further
    # lines: dV_motion/dt from the piston and the muscle, then dp/dt = −dV/dt / C(p)
    sdot = p[I_RATIO] * dxa
    lb = p[I_LMID] - xm
    lt = p[I_LMID] + xm
    vb_motion, vt_motion = _motion_volumes_at(xm, xa, p)
    dvb = -p[I_ACYL] * sdot - muscle_dvdl_m2(lb, p) * vm
    dvt = p[I_ACYL] * sdot + muscle_dvdl_m2(lt, p) * vm
    cb = line_compliance_m3_per_pa(pb, vb_motion, p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM])
    ct = line_compliance_m3_per_pa(pt, vt_motion, p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM])
    dy[0] = w
    dy[1] = torque / p[I_I]
    dy[2] = dxa
    dy[3] = (v_cmd - va) / p[I_TAU]
    dy[4] = -dvb / cb
    dy[5] = -dvt / ct


@jit
def twin_rk4_step(y: FloatArray, u: float, dt: float, p: FloatArray, ws: FloatArray) -> None:
    """One classical RK4 step of length ``dt``, in place on ``y``; ``ws`` is (5, 6) scratch."""
    k1, k2, k3, k4, tmp = ws[0], ws[1], ws[2], ws[3], ws[4]
    twin_rates(y, u, p, k1)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + 0.5 * dt * k1[i]
    twin_rates(tmp, u, p, k2)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + 0.5 * dt * k2[i]
    twin_rates(tmp, u, p, k3)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + dt * k3[i]
    twin_rates(tmp, u, p, k4)
    for i in range(N_TWIN_STATES):
        y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@jit
def oil_volumes_at_zero_gauge_m3(y: FloatArray, p: FloatArray) -> tuple[float, float]:
    """Each line's oil mass (as volume at zero gauge): constant in a closed line."""
    vb, vt = motion_volumes_m3(y[0], y[2], p)
    ob = oil_volume_at_zero_gauge_m3(y[4], vb, p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM])
    ot = oil_volume_at_zero_gauge_m3(y[5], vt, p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM])
    return ob, ot


@jit
def static_pressures_pa(
    theta: float, x_a: float, p: FloatArray, pb_guess: float, pt_guess: float
) -> tuple[float, float]:
    """Line pressures at (θ, x_a) from the lines' oil masses (no dynamics)."""
    vb, vt = motion_volumes_m3(theta, x_a, p)
    pb = line_pressure_pa(
        vb, p[I_VOIL0B], p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM], pb_guess
    )
    pt = line_pressure_pa(
        vt, p[I_VOIL0T], p[I_VTUBE], p[I_BETAT], p[I_BETAO], p[I_VAIR0], p[I_PATM], pt_guess
    )
    return pb, pt


@jit
def allocate_rod_position_m(
    theta: float,
    u_desired_n: float,
    x_guess: float,
    pb_guess: float,
    pt_guess: float,
    p: FloatArray,
    slope_guess: float = 0.0,
) -> tuple[float, float, float, float]:
    """The chain's static inverse: the rod position that delivers U = F_ct − F_cb at θ.

    Returns (x_a, p_b, p_t, dU/dx_a), the last for warm-starting the next call. U falls
    monotonically as the rod pushes (biceps pressure up, triceps down), so a secant
    search from the warm start ``x_guess`` (line pressures and, when given, the last
    slope ``slope_guess`` warm-started too) converges in a step or two; it falls back to
    bisection if a step leaves the bracket. Outside the reachable range the nearest end of the stroke
    is returned (the actuator's limit).
    """
    lo = 0.0
    hi = p[I_STROKE]
    x = min(max(x_guess, lo), hi)
    pb, pt = static_pressures_pa(theta, x, p, pb_guess, pt_guess)
    fb, ft = contractile_forces_n(theta, pb, pt, p)
    g = ft - fb - u_desired_n
    if slope_guess < 0.0:  # the last sample's dU/dx: one Newton step instead of a probe
        x1 = min(max(x - g / slope_guess, lo), hi)
        if x1 == x:
            x1 = x + (1e-7 if x < hi else -1e-7)
    else:
        x1 = x + (1e-5 if x < hi - 1e-5 else -1e-5)
    pb1, pt1 = static_pressures_pa(theta, x1, p, pb, pt)
    fb, ft = contractile_forces_n(theta, pb1, pt1, p)
    g1 = ft - fb - u_desired_n
    for _ in range(60):
        slope = (g1 - g) / (x1 - x) if x1 != x else slope_guess
        if abs(g1) < 1e-3:
            return x1, pb1, pt1, slope
        if g1 > 0.0:
            lo = max(lo, x1)
        else:
            hi = min(hi, x1)
        x_new = x1 - g1 / slope if slope < 0.0 else 0.5 * (lo + hi)
        if not (lo <= x_new <= hi):
            if x_new > hi and hi == p[I_STROKE]:
                x_new = hi
            elif x_new < lo and lo == 0.0:
                x_new = lo
            else:
                x_new = 0.5 * (lo + hi)
        x, g, pb, pt = x1, g1, pb1, pt1
        x1 = x_new
        pb1, pt1 = static_pressures_pa(theta, x1, p, pb, pt)
        fb, ft = contractile_forces_n(theta, pb1, pt1, p)
        g1 = ft - fb - u_desired_n
        if (x1 == p[I_STROKE] and g1 > 0.0) or (x1 == 0.0 and g1 < 0.0) or hi - lo < 1e-12:
            return x1, pb1, pt1, slope_guess
    return x1, pb1, pt1, slope_guess


# -- packing --------------------------------------------------------------------------------


def mid_force_per_pa_m2(params: RigParams) -> float:
    """Force per pascal of either muscle at the mid angle (ε = mid contraction)."""
    g, tw = params.muscle.geometry, params.twin
    a0 = g.braid_angle_rad
    k = g.tondu_k if tw.muscle_law == "tondu-lopez" else 1.0
    area = math.pi * g.rest_diameter_m**2 / 4
    return area * (3 * (1 - k * tw.mid_contraction) ** 2 / math.tan(a0) ** 2 - 1 / math.sin(a0) ** 2)


def precharge_pa(params: RigParams) -> tuple[float, float]:
    """(biceps, triceps) pre-charge: the given ones, or the biceps one that holds the load
    still at the mid angle with the rod at mid stroke (passive terms vanish there)."""
    pc = params.twin.precharge
    if pc.biceps_pa is not None:
        return pc.biceps_pa, pc.triceps_pa
    torque = params.joint.gravity_torque_n_m * _SQRT_HALF
    return pc.triceps_pa + torque / (
        params.joint.muscle_moment_arm_m * mid_force_per_pa_m2(params)
    ), pc.triceps_pa


def pack_twin(params: RigParams) -> FloatArray:
    """The twin's parameters as the float64 vector its equations take."""
    _j, m, tw = params.joint, params.muscle, params.twin
    g = m.geometry
    braid = Braid.from_rest(g)
    a0 = g.braid_angle_rad
    th = thesis.pack(params)
    wall = (
        math.pi
        / 4
        * (g.rest_diameter_m**2 - (g.rest_diameter_m - 2 * tw.muscle_wall_m) ** 2)
        * g.rest_length_m
    )
    act, cyl, line = tw.actuator, tw.cylinder, tw.line
    v_cyl_mid = cyl.area_m2 * cyl.stroke_m / 2 + cyl.dead_volume_m3
    l_mid = g.rest_length_m * (1 - tw.mid_contraction)
    v_muscle_mid = (braid.thread_length_m**2 * l_mid - l_mid**3) / (4 * math.pi * braid.turns**2) - wall
    v_air0 = line.air_fraction * (v_cyl_mid + line.tube_volume_m3 + v_muscle_mid)
    p = np.zeros(N_TWIN_PACKED)
    p[[I_I, I_W, I_R, I_TMIN, I_TMAX, I_KSTOP, I_CSTOP]] = th[
        [
            thesis.I_INERTIA,
            thesis.I_W,
            thesis.I_R,
            thesis.I_TMIN,
            thesis.I_TMAX,
            thesis.I_KSTOP,
            thesis.I_CSTOP,
        ]
    ]
    p[I_KI0 : I_KI2 + 1] = m.stiffness_inflation.coefficients()
    p[I_KD0 : I_KD2 + 1] = m.stiffness_deflation.coefficients()
    p[I_CI0 : I_CI2 + 1] = m.damping_inflation.coefficients()
    p[I_CD0 : I_CD2 + 1] = m.damping_deflation.coefficients()
    p[I_AM] = math.pi * g.rest_diameter_m**2 / 4
    p[I_LA] = 3 / math.tan(a0) ** 2
    p[I_LB] = 1 / math.sin(a0) ** 2
    p[I_LK] = g.tondu_k if tw.muscle_law == "tondu-lopez" else 1.0
    p[I_L0] = g.rest_length_m
    p[I_LMID] = l_mid
    p[I_B2] = braid.thread_length_m**2
    p[I_4PIN2] = 4 * math.pi * braid.turns**2
    p[I_VWALL] = wall
    p[I_ACYL] = cyl.area_m2
    p[I_RATIO] = tw.rocker.ratio
    p[I_XMID] = act.stroke_m / 2
    p[I_STROKE] = act.stroke_m
    p[I_V0] = act.no_load_speed_m_per_s
    p[I_FDYN] = act.dynamic_force_n
    p[I_TAU] = act.motor_time_constant_s
    p[I_MODE] = 0.0 if act.input_mode == "voltage" else 1.0
    p[I_KPOS] = act.position_gain_per_s
    p[I_VSUP] = act.supply_voltage_v
    p[I_FC] = cyl.seal_coulomb_n
    p[I_CV] = cyl.seal_viscous_n_s_per_m
    p[I_VS] = cyl.seal_smoothing_m_per_s
    p[I_VCYLMID] = v_cyl_mid
    p[I_VTUBE] = line.tube_volume_m3
    p[I_BETAT] = line.tube_bulk_modulus_pa
    p[I_BETAO] = line.oil_bulk_modulus_pa
    p[I_VAIR0] = v_air0
    p[I_PATM] = line.atmospheric_pressure_pa
    p[I_PMAX] = tw.max_pressure_pa
    p[I_FSTATIC] = act.static_force_n
    pb0, pt0 = precharge_pa(params)
    y0 = np.array([0.0, 0.0, act.stroke_m / 2, 0.0, pb0, pt0])
    p[I_VOIL0B], p[I_VOIL0T] = oil_volumes_at_zero_gauge_m3(y0, p)
    return p
