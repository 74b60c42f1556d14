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
  with inflation coefficients while that muscle contracts or rests, deflation while it
  extends (:func:`hamlab.muscle.passive.passive_force_n`).
* Joint: I θ̈ = −W sin(π/4 + θ) + (F_b − F_t) r cos θ + τ_stop + τ_ext, as (3.5), with
  the external torque τ_ext (N m, + = flexion; a person's arm) in the appended packed
  slot :data:`I_TAU_EXT` (0 as packed; the plain loop sets it from a torque profile).
* Actuator: rod speed lags the motor's command (:func:`actuator_speed_command`) by the
  motor time constant; limit switches stop it at both ends of its stroke.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import inline_jit, jit
from hamlab.hydraulics.actuator import actuator_speed_command, duty_budget_update, seal_friction_n
from hamlab.hydraulics.line import (
    line_compliance_m3_per_pa,
    line_pressure_pa,
    oil_volume_at_zero_gauge_m3,
)
from hamlab.muscle.geometry import Braid, braid_dvdl_m2, braid_volume_m3
from hamlab.muscle.hysteresis import MAX_ELEMENTS, slip_commit, slip_force_n, slip_rate
from hamlab.muscle.passive import pack_passive, passive_force_n
from hamlab.muscle.static import law_constants, tondu_lopez_per_pa_m2
from hamlab.params.models import RigParams
from hamlab.plant import joint
from hamlab.plant import safe_stop as ss
from hamlab.plant import thesis_dynamics as thesis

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
    I_DUTY_CYCLE,
    I_DUTY_CAP,
) = range(53)
#: Appended: the external torque on the joint, N m (+ = flexion); 0 as packed.
I_TAU_EXT = 53
# -- appended: the muscles' friction hysteresis (hamlab.muscle.hysteresis), after the base
# layout so other slots keep their places. I_HN = 0 turns it off (the default).
I_HN = 54  # number of Maxwell-slip elements per muscle
I_HREL = I_HN + 1  # 1: slip force = scale × the static contractile force; 0: scale in N
I_HSCALE = I_HN + 2  # the total slip force (fraction, or N)
I_HW = I_HN + 3  # weights w_1..w_MAX (sum 1)
I_HD = I_HW + MAX_ELEMENTS  # break-away displacements δ_1..δ_MAX (m)
N_TWIN_PACKED = I_HD + MAX_ELEMENTS
#: States the RK4 integrates; with hysteresis on, 2 N element states follow (biceps
#: elements, then triceps), advanced after each step by the exact play-operator update.
N_TWIN_STATES = 6


# -- pure per-component pieces ------------------------------------------------------------


@jit
def force_per_pa_m2(eps: float, p: FloatArray) -> float:
    """Contractile force per pascal at contraction ε (the static law), never negative."""
    return float(max(tondu_lopez_per_pa_m2(eps, p[I_AM], p[I_LA], p[I_LB], p[I_LK]), 0.0))


@jit
def muscle_oil_volume_m3(length_m: float, p: FloatArray) -> float:
    """Oil inside one muscle: the braid's volume (b² L − L³)/(4πn²) less the rubber wall."""
    return float(braid_volume_m3(length_m, p[I_B2], p[I_4PIN2]) - p[I_VWALL])


@jit
def muscle_dvdl_m2(length_m: float, p: FloatArray) -> float:
    """dV/dL = (b² − 3L²)/(4πn²) of the braid (negative: shortening swallows oil)."""
    return float(braid_dvdl_m2(length_m, p[I_B2], p[I_4PIN2]))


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
def actuator_force_n(p_b: float, p_t: float, v_a: float, p: FloatArray) -> float:
    """Force the rod must push with: the pressure difference on the pistons plus seals."""
    sdot = p[I_RATIO] * v_a
    f_seal = seal_friction_n(sdot, p[I_FC], p[I_CV], p[I_VS])
    return float(p[I_RATIO] * (p[I_ACYL] * (p_b - p_t) + 2.0 * f_seal))


@jit
def _hysteresis_n(xm: float, fcb: float, fct: float, yc: FloatArray, p: FloatArray) -> tuple[float, float]:
    """(biceps, triceps) friction forces at muscle displacement ``xm`` from the committed
    element states of ``yc`` (zero when off, or when ``yc`` holds no element states, as
    in the static solves, which are taken with the elements relaxed)."""
    n = int(p[I_HN])
    if n == 0 or yc.shape[0] < N_TWIN_STATES + 2 * n:
        return 0.0, 0.0
    dx = xm - p[I_R] * math.sin(yc[0])
    sb = p[I_HSCALE] * fcb if p[I_HREL] == 1.0 else p[I_HSCALE]
    st = p[I_HSCALE] * fct if p[I_HREL] == 1.0 else p[I_HSCALE]
    hb = slip_force_n(yc, N_TWIN_STATES, dx, p, I_HW, I_HD, n, sb)
    ht = slip_force_n(yc, N_TWIN_STATES + n, -dx, p, I_HW, I_HD, n, st)
    return hb, ht


@jit
def _rates(y: FloatArray, yc: FloatArray, u: float, p: FloatArray, dy: FloatArray) -> None:
    """dy[:6]/dt at the (stage) state ``y``; the friction elements' committed states are
    read from ``yc`` (the state at the start of the step)."""
    th, w, xa, va, pb, pt = y[0], y[1], y[2], y[3], y[4], y[5]
    s_th = math.sin(th)
    c_th = math.cos(th)
    r = p[I_R]
    xm = r * s_th
    vm = r * c_th * w
    fcb, fct = _contractile_at(xm, pb, pt, p)
    fb = fcb + passive_force_n(xm, vm, p, I_KI0)
    ft = fct + passive_force_n(-xm, -vm, p, I_KI0)
    if p[I_HN] > 0.0:  # friction opposes each muscle's contraction (hamlab.muscle.hysteresis)
        hb, ht = _hysteresis_n(xm, fcb, fct, yc, p)
        fb -= hb
        ft -= ht
    torque = joint.gravity_torque_n_m(s_th, c_th, p[I_W]) + (fb - ft) * r * c_th
    torque += joint.stop_torque_n_m(th, w, p[I_TMIN], p[I_TMAX], p[I_KSTOP], p[I_CSTOP])
    torque += p[I_TAU_EXT]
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
def twin_rates(y: FloatArray, u: float, p: FloatArray, dy: FloatArray) -> None:
    """dy/dt of the twin into ``dy`` (pure: depends only on y, u and p).

    With hysteresis on and ``y``, ``dy`` holding the element states, their rates are the
    Maxwell-slip ODE (for adaptive integrators); :func:`twin_rk4_step` instead advances
    them exactly by the play-operator update.
    """
    _rates(y, y, u, p, dy)
    n = int(p[I_HN])
    if n > 0 and dy.shape[0] >= N_TWIN_STATES + 2 * n and y.shape[0] >= N_TWIN_STATES + 2 * n:
        vm = p[I_R] * math.cos(y[0]) * y[1]
        for i in range(n):
            d = p[I_HD + i]
            dy[N_TWIN_STATES + i] = slip_rate(y[N_TWIN_STATES + i], vm, d)
            dy[N_TWIN_STATES + n + i] = slip_rate(y[N_TWIN_STATES + n + i], -vm, d)


@jit
def twin_rk4_step(y: FloatArray, u: float, dt: float, p: FloatArray, ws: FloatArray) -> None:
    """One classical RK4 step of length ``dt``, in place on ``y``; ``ws`` is (5, 6) scratch.

    Friction elements (if any) are held at their committed states through the stages, the
    stage forces taken by the play operator from there; after the step they advance by the
    step's displacement (exact for the play operator, so rate independent)."""
    k1, k2, k3, k4, tmp = ws[0], ws[1], ws[2], ws[3], ws[4]
    n = int(p[I_HN])
    xm0 = p[I_R] * math.sin(y[0]) if n > 0 else 0.0
    _rates(y, y, u, p, k1)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + 0.5 * dt * k1[i]
    _rates(tmp, y, u, p, k2)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + 0.5 * dt * k2[i]
    _rates(tmp, y, u, p, k3)
    for i in range(N_TWIN_STATES):
        tmp[i] = y[i] + dt * k3[i]
    _rates(tmp, y, u, p, k4)
    for i in range(N_TWIN_STATES):
        y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if n > 0 and y.shape[0] >= N_TWIN_STATES + 2 * n:
        dx = p[I_R] * math.sin(y[0]) - xm0
        slip_commit(y, N_TWIN_STATES, dx, p, I_HD, n)
        slip_commit(y, N_TWIN_STATES + n, -dx, p, I_HD, n)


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


def _law_k(params: RigParams) -> float:
    return params.muscle.geometry.tondu_k if params.twin.muscle_law == "tondu-lopez" else 1.0


def mid_force_per_pa_m2(params: RigParams) -> float:
    """Force per pascal of either muscle at the mid angle (ε = mid contraction)."""
    g = params.muscle.geometry
    consts = law_constants(g.rest_diameter_m, g.braid_angle_rad)
    return float(tondu_lopez_per_pa_m2(params.twin.mid_contraction, *consts, _law_k(params)))


def precharge_pa(
    params: RigParams, *, scale: npt.ArrayLike = 1.0, gravity_torque_n_m: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """(biceps, triceps) pre-charge: the preset's, or the biceps one that holds the load
    still at the mid angle with the rod at mid stroke (passive terms vanish there).

    ``scale`` multiplies the preset's pre-charges and ``gravity_torque_n_m`` replaces the
    load's peak torque W (both may be arrays: the variants of a robustness study); a
    given ``biceps_pa`` is scaled, never replaced.
    """
    pc = params.twin.precharge
    pt = np.asarray(scale, dtype=float) * pc.triceps_pa
    if pc.biceps_pa is not None:
        pb = np.asarray(scale, dtype=float) * pc.biceps_pa
        return (pb, pt) if pb.ndim else (float(pb), float(pt))  # type: ignore[return-value]
    w = params.joint.gravity_torque_n_m if gravity_torque_n_m is None else np.asarray(gravity_torque_n_m)
    pb = pt - np.asarray(joint.gravity_torque_n_m(0.0, 1.0, 1.0)) * w / (
        params.joint.muscle_moment_arm_m * mid_force_per_pa_m2(params)
    )
    return (pb, pt) if np.ndim(pb) else (float(pb), float(pt))  # type: ignore[return-value]


def pack_twin(params: RigParams) -> FloatArray:
    """The twin's parameters as the float64 vector its equations take."""
    _j, m, tw = params.joint, params.muscle, params.twin
    g = m.geometry
    braid = Braid.from_rest(g)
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
    b2, four_pi_n2 = braid.volume_constants
    v_muscle_mid = float(braid_volume_m3(l_mid, b2, four_pi_n2)) - wall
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
    p[I_KI0 : I_CD2 + 1] = pack_passive(m)
    p[I_AM], p[I_LA], p[I_LB] = law_constants(g.rest_diameter_m, g.braid_angle_rad)
    p[I_LK] = _law_k(params)
    p[I_L0] = g.rest_length_m
    p[I_LMID] = l_mid
    p[I_B2], p[I_4PIN2] = b2, four_pi_n2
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
    p[I_DUTY_CYCLE] = act.duty_cycle
    p[I_DUTY_CAP] = act.duty_budget_s
    p[I_TAU_EXT] = 0.0  # no external torque unless a loop sets one
    pb0, pt0 = precharge_pa(params)
    y0 = np.array([0.0, 0.0, act.stroke_m / 2, 0.0, pb0, pt0])
    p[I_VOIL0B], p[I_VOIL0T] = oil_volumes_at_zero_gauge_m3(y0, p)
    _pack_hysteresis(params, p)
    return p


def n_hysteresis_states(params: RigParams) -> int:
    """How many friction-element states the twin adds (0 with the hysteresis off)."""
    h = params.muscle.hysteresis
    return 2 * h.n_elements if h.enabled else 0


def _pack_hysteresis(params: RigParams, p: FloatArray) -> None:
    h = params.muscle.hysteresis
    if not h.enabled:
        return  # I_HN stays 0: the twin of before, bit for bit
    w, d = h.elements()
    p[I_HN] = h.n_elements
    p[I_HREL] = 0.0 if h.slip_force_n is not None else 1.0
    p[I_HSCALE] = h.slip_force_n if h.slip_force_n is not None else h.slip_force_fraction
    p[I_HW : I_HW + h.n_elements] = w
    p[I_HD : I_HD + h.n_elements] = d


# -- parts of the sample-by-sample loop (uniform across plants; see hamlab.sim.fastpath) --

N_STATES = N_TWIN_STATES
EXTRA_NAMES = (
    "rod_position_m",
    "rod_speed_m_per_s",
    "biceps_pressure_pa",
    "triceps_pressure_pa",
    "actuator_force_n",
    "u_force_n",
    "duty_budget_s",
)
N_EXTRA = 7
MONITOR_NAMES = (
    "max_biceps_pressure_pa",
    "max_triceps_pressure_pa",
    "min_line_pressure_pa",
    "max_actuator_force_n",
    "rod_at_end_of_stroke_samples",
    "duty_budget_s",
    "duty_budget_min_s",
    "over_pressure_samples",
    "holding_force_exceeded_samples",
    "max_abs_u_force_n",
)
(
    MON_MAX_PB,
    MON_MAX_PT,
    MON_MIN_P,
    MON_MAX_F_ACT,
    MON_ROD_LIMIT,
    MON_DUTY,
    MON_DUTY_MIN,
    MON_OVER_PRESSURE,
    MON_OVER_HOLDING,
    MON_MAX_ABS_U_FORCE,
) = range(10)
N_MONITORS = 10


def monitors_init(p: FloatArray) -> FloatArray:
    """The monitor statistics at the start of a run: extremes empty, duty budget full."""
    mon = np.zeros(N_MONITORS)
    mon[MON_MIN_P] = np.inf
    mon[MON_DUTY] = p[I_DUTY_CAP]
    mon[MON_DUTY_MIN] = p[I_DUTY_CAP]
    return mon


@inline_jit
def loop_substep(y: FloatArray, u: float, h: float, p: FloatArray, ws: FloatArray) -> None:
    """One RK4 step of length h under the held command, in place on y."""
    twin_rk4_step(y, u, h, p, ws)


@inline_jit
def loop_observe(y: FloatArray, p: FloatArray, truth: FloatArray) -> None:
    """The twin's true signals in the loop's layout: angle, rate, rod, both pressures."""
    truth[0] = y[0]
    truth[1] = y[1]
    truth[2] = y[2]
    truth[3] = y[4]
    truth[4] = y[5]


@inline_jit
def loop_sample(y: FloatArray, u: float, p: FloatArray, mon: FloatArray, extra: FloatArray) -> float:
    """The chain's monitors at a sample (true values), its recorded signals into ``extra``;
    returns 1.0 while the joint is past an end stop."""
    fcb, fct = contractile_forces_n(y[0], y[4], y[5], p)
    f_act = actuator_force_n(y[4], y[5], y[3], p)
    extra[0] = y[2]
    extra[1] = y[3]
    extra[2] = y[4]
    extra[3] = y[5]
    extra[4] = f_act
    extra[5] = fct - fcb
    extra[6] = mon[MON_DUTY]
    mon[MON_MAX_PB] = max(mon[MON_MAX_PB], y[4])
    mon[MON_MAX_PT] = max(mon[MON_MAX_PT], y[5])
    mon[MON_MIN_P] = min(mon[MON_MIN_P], min(y[4], y[5]))
    mon[MON_MAX_F_ACT] = max(mon[MON_MAX_F_ACT], abs(f_act))
    mon[MON_MAX_ABS_U_FORCE] = max(mon[MON_MAX_ABS_U_FORCE], abs(fct - fcb))
    if y[2] >= p[I_STROKE] or y[2] <= 0.0:
        mon[MON_ROD_LIMIT] += 1.0
    if max(y[4], y[5]) > p[I_PMAX]:
        mon[MON_OVER_PRESSURE] += 1.0
    if abs(f_act) > p[I_FSTATIC]:
        mon[MON_OVER_HOLDING] += 1.0
    return 1.0 if (y[0] > p[I_TMAX] or y[0] < p[I_TMIN]) else 0.0


@inline_jit
def loop_hold(y: FloatArray, ts: float, p: FloatArray, mon: FloatArray) -> None:
    """After a hold interval: the motor's thermal budget (running while the rod moves)."""
    running = abs(y[3]) > 0.01 * p[I_V0]
    mon[MON_DUTY] = duty_budget_update(mon[MON_DUTY], running, ts, p[I_DUTY_CYCLE], p[I_DUTY_CAP])
    mon[MON_DUTY_MIN] = min(mon[MON_DUTY_MIN], mon[MON_DUTY])


@inline_jit
def safe_stop(
    p: FloatArray,
    lim: FloatArray,
    ist: FloatArray,
    meas: FloatArray,
    u_prev: float,
    have_prev: float,
    dt: float,
) -> float:
    """The twin's safe stop (:mod:`hamlab.plant.safe_stop`). Voltage input: category 1,
    pressure-aware (a damper on the lines' pressure difference for the controlled phase,
    relief of a line above the relief pressure at any time, else 0 V). Position input:
    hold the rod where it was measured at the stop's first sample."""
    first = ss.begin(lim, ist, dt)
    if first:
        ist[ss.I_STOP_DP] = math.nan
        ist[ss.I_STOP_RATE] = 0.0
    u = ss.preset_choice(lim, ist, u_prev, have_prev)
    if u == u:
        return float(u)
    if p[I_MODE] != 0.0:
        if ist[ss.I_STOP_HOLD] != ist[ss.I_STOP_HOLD]:
            rod = meas[2]
            ist[ss.I_STOP_HOLD] = ss.clip_input(
                lim, rod if rod == rod else (u_prev if have_prev != 0.0 else p[I_XMID])
            )
        return float(ist[ss.I_STOP_HOLD])
    damper, relief = ss.pressure_terms(lim, ist, meas[3], meas[4], dt)
    return float(ss.clip_input(lim, damper + relief))


def stop_phase_s(p: FloatArray) -> float:
    """How long the safe stop's controlled phase lasts (s): the damper's, in voltage mode."""
    return ss.STOP_S if p[I_MODE] == 0.0 else 0.0
