"""The compiled closed loop of the rig twin (same timing as :mod:`hamlab.sim.kernel`).

Per control sample: the sensor reads θ (the rod's feedback potentiometer is read
ideally); the controller computes the actuator command; the command is held while the
6-state twin takes RK4 steps. On the way the loop keeps the monitors the result reports:
peak line pressures against their rating, the rod at its ends, the actuator's holding
force, and the 20 % duty cycle's thermal budget.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import prange

from hamlab._jit import jit, parallel_jit
from hamlab.control.backstepping import backstepping_law
from hamlab.control.base import KIND_BACKSTEPPING, KIND_CASCADE, KIND_OPEN_LOOP
from hamlab.control.cascade import S_UD, S_XD, cascade_step
from hamlab.control.pid import pid_step
from hamlab.hydraulics.actuator import duty_budget_update
from hamlab.plant import thesis
from hamlab.plant import twin_model as tm
from hamlab.sim import kernel
from hamlab.sim.kernel import (
    S_CONTACT_SAMPLES,
    S_DIVERGED,
    S_EFFORT,
    S_FINAL_THETA,
    S_MAX_ABS_U,
    S_REF_MAX,
    S_REF_MIN,
    sensor_noise,
    track_error,
)
from hamlab.sim.sensor import measure

FloatArray = npt.NDArray[np.float64]

(
    C_THETA,
    C_OMEGA,
    C_THETA_MEAS,
    C_OMEGA_MEAS,
    C_U_CMD,
    C_U_APP,
    C_CONTACT,
    C_ROD,
    C_ROD_SPEED,
    C_PB,
    C_PT,
    C_F_ACT,
    C_U_FORCE,
    C_U_DESIRED,
    C_DUTY,
    C_ROD_TARGET,
) = range(16)
N_COLS = 16
# The first statistics are the thesis kernel's, at the same places (``track_error``
# writes them); the twin's monitors follow.
(
    S_MAX_PB,
    S_MAX_PT,
    S_MIN_P,
    S_MAX_F_ACT,
    S_ROD_LIMIT_SAMPLES,
    S_DUTY_MIN,
    S_OVER_PRESSURE_SAMPLES,
    S_OVER_HOLDING_SAMPLES,
    S_MAX_ABS_U_FORCE,
) = range(kernel.N_STATS, kernel.N_STATS + 9)
N_STATS = kernel.N_STATS + 9


@jit
def run_twin_core(
    y0: FloatArray,
    n: int,
    n_sub: int,
    ts: float,
    p: FloatArray,
    kind: int,
    cp: FloatArray,
    cst: FloatArray,
    model: FloatArray,
    ref: FloatArray,
    u_open: FloatArray,
    noise: FloatArray,
    noise_std: float,
    q: FloatArray,
    qst: FloatArray,
    umin: float,
    umax: float,
    i_start: int,
    duty_cycle: float,
    duty_capacity_s: float,
    record: bool,
    out: FloatArray,
) -> FloatArray:
    """Run n control samples of the twin; fill ``out`` if ``record``; return statistics."""
    stats = np.zeros(N_STATS)
    stats[S_REF_MIN] = np.inf
    stats[S_REF_MAX] = -np.inf
    stats[S_MIN_P] = np.inf
    stats[S_DUTY_MIN] = duty_capacity_s
    y = y0.copy()
    ws = np.zeros((5, tm.N_TWIN_STATES))
    dt = ts / n_sub
    n_model = thesis.N_PACKED
    thesis_model = model[:n_model]
    twin_model = model[n_model:]
    duty = duty_capacity_s
    p_max = p[tm.I_PMAX]
    for k in range(n + 1):
        ym, vm = measure(y[0], y[1], sensor_noise(noise, k, noise_std), q, qst)
        r = ref[k, 0]
        u_des = np.nan
        x_des = np.nan
        if kind == KIND_OPEN_LOOP:
            u = u_open[k]
        elif kind == KIND_CASCADE:
            u = cascade_step(cp, cst, thesis_model, twin_model, ym, vm, y[2], r, ref[k, 1], ref[k, 2])
            u_des = cst[S_UD]
            x_des = cst[S_XD]
        elif kind == KIND_BACKSTEPPING:
            u = backstepping_law(ym, vm, r, ref[k, 1], ref[k, 2], cp[0], thesis_model)
        else:
            u = pid_step(cp, cst, r, ym, ts)
        ua = min(max(u, umin), umax)
        fcb, fct = tm.contractile_forces_n(y[0], y[4], y[5], p)
        f_act = tm.actuator_force_n(y[4], y[5], y[3], p)
        contact = 1.0 if (y[0] > p[tm.I_TMAX] or y[0] < p[tm.I_TMIN]) else 0.0
        at_limit = y[2] >= p[tm.I_STROKE] or y[2] <= 0.0
        if record:
            out[k, C_THETA] = y[0]
            out[k, C_OMEGA] = y[1]
            out[k, C_THETA_MEAS] = ym
            out[k, C_OMEGA_MEAS] = vm
            out[k, C_U_CMD] = u
            out[k, C_U_APP] = ua
            out[k, C_CONTACT] = contact
            out[k, C_ROD] = y[2]
            out[k, C_ROD_SPEED] = y[3]
            out[k, C_PB] = y[4]
            out[k, C_PT] = y[5]
            out[k, C_F_ACT] = f_act
            out[k, C_U_FORCE] = fct - fcb
            out[k, C_U_DESIRED] = u_des
            out[k, C_DUTY] = duty
            out[k, C_ROD_TARGET] = x_des
        track_error(stats, k, i_start, r, y[0])
        stats[S_CONTACT_SAMPLES] += contact
        stats[S_MAX_PB] = max(stats[S_MAX_PB], y[4])
        stats[S_MAX_PT] = max(stats[S_MAX_PT], y[5])
        stats[S_MIN_P] = min(stats[S_MIN_P], min(y[4], y[5]))
        stats[S_MAX_F_ACT] = max(stats[S_MAX_F_ACT], abs(f_act))
        stats[S_MAX_ABS_U_FORCE] = max(stats[S_MAX_ABS_U_FORCE], abs(fct - fcb))
        if at_limit:
            stats[S_ROD_LIMIT_SAMPLES] += 1.0
        if max(y[4], y[5]) > p_max:
            stats[S_OVER_PRESSURE_SAMPLES] += 1.0
        if abs(f_act) > p[tm.I_FSTATIC]:
            stats[S_OVER_HOLDING_SAMPLES] += 1.0
        if k < n:
            stats[S_MAX_ABS_U] = max(stats[S_MAX_ABS_U], abs(ua))
            stats[S_EFFORT] += abs(ua) * ts
            for _ in range(n_sub):
                tm.twin_rk4_step(y, ua, dt, p, ws)
            running = abs(y[3]) > 0.01 * p[tm.I_V0]
            duty = duty_budget_update(duty, running, ts, duty_cycle, duty_capacity_s)
            stats[S_DUTY_MIN] = min(stats[S_DUTY_MIN], duty)
            finite = True
            for i in range(tm.N_TWIN_STATES):
                if not math.isfinite(y[i]):
                    finite = False
            if not finite:
                stats[S_DIVERGED] = 1.0
                if record:
                    out[k + 1 :, :] = np.nan
                break
    stats[S_FINAL_THETA] = y[0]
    return stats


@parallel_jit
def run_twin_batch(
    plants: FloatArray,
    y0s: FloatArray,
    n: int,
    n_sub: int,
    ts: float,
    kind: int,
    cp: FloatArray,
    cst0: FloatArray,
    model: FloatArray,
    ref: FloatArray,
    u_open: FloatArray,
    noise_stds: FloatArray,
    seeds: npt.NDArray[np.int64],
    q: FloatArray,
    umin: float,
    umax: float,
    i_start: int,
    duty_cycle: float,
    duty_capacity_s: float,
) -> FloatArray:
    """One twin closed loop per row of ``plants`` (packed twins) and ``y0s``, in parallel."""
    n_var = plants.shape[0]
    stats = np.empty((n_var, N_STATS))
    no_noise = np.empty(0)
    no_out = np.empty((0, N_COLS))
    for b in prange(n_var):
        cst = cst0.copy()
        qst = np.zeros(3)
        if noise_stds[b] > 0.0:
            np.random.seed(seeds[b])  # noqa: NPY002 (numba: per-thread state)
        stats[b, :] = run_twin_core(
            y0s[b],
            n,
            n_sub,
            ts,
            plants[b],
            kind,
            cp,
            cst,
            model,
            ref,
            u_open,
            no_noise,
            noise_stds[b],
            q,
            qst,
            umin,
            umax,
            i_start,
            duty_cycle,
            duty_capacity_s,
            False,
            no_out,
        )
    return stats
