"""The compiled closed loop: sampler, sensor, controller, saturation, ZOH, RK4 plant.

Timing, per control sample k at t_k = k T:

1. the sensor reads the plant state x(t_k);
2. the controller computes u_k from that reading and the reference at t_k;
3. u_k is saturated to the plant's input limits and held (zero-order hold) over
   [t_k, t_{k+1}), during which the plant takes ``n_sub`` RK4 steps of T/n_sub.

No computation delay is modelled (the USB DAQ of the thesis has none that matters at
1 ms next to the plant's time constants). Everything here calls the same numba functions
as the Python API: :mod:`hamlab.plant.thesis`, :mod:`hamlab.control.backstepping`,
:mod:`hamlab.control.pid` and :mod:`hamlab.sim.sensor`.

The loop computes its summary statistics on the fly, so a batch run (:func:`run_batch_states`,
parallel over variants with ``prange``) never stores trajectories.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import prange

from hamlab._jit import jit, parallel_jit
from hamlab.control.adaptive import adaptive_step
from hamlab.control.backstepping import backstepping_law
from hamlab.control.base import KIND_ADAPTIVE, KIND_BACKSTEPPING, KIND_OPEN_LOOP
from hamlab.control.pid import pid_step
from hamlab.plant import thesis
from hamlab.sim.sensor import measure

FloatArray = npt.NDArray[np.float64]

# Columns of the recorded trajectory.
C_THETA, C_OMEGA, C_THETA_MEAS, C_OMEGA_MEAS, C_U_CMD, C_U_APP, C_CONTACT = range(7)
N_COLS = 7
# Entries of the statistics vector (errors are reference − true angle, rad).
(
    S_MAX_ERR,
    S_SUM_SQ,
    S_COUNT,
    S_CONTACT_SAMPLES,
    S_MAX_ABS_U,
    S_EFFORT,
    S_DIVERGED,
    S_REF_MIN,
    S_REF_MAX,
    S_FINAL_THETA,
) = range(10)
N_STATS = 10


@jit
def sensor_noise(noise: FloatArray, k: int, noise_std: float) -> float:
    """The k-th noise sample: from ``noise`` if given, else drawn (seeded by the caller)."""
    if noise.shape[0] > 0:
        return float(noise[k])
    if noise_std > 0.0:
        return float(np.random.normal(0.0, noise_std))  # noqa: NPY002 (numba: per-thread state)
    return 0.0


@jit
def track_error(stats: FloatArray, k: int, i_start: int, r: float, theta: float) -> None:
    """Reference range and, inside the metrics window, max and squared tracking error."""
    stats[S_REF_MIN] = min(stats[S_REF_MIN], r)
    stats[S_REF_MAX] = max(stats[S_REF_MAX], r)
    if k >= i_start:
        e = abs(r - theta)
        stats[S_MAX_ERR] = max(stats[S_MAX_ERR], e)
        stats[S_SUM_SQ] += e * e
        stats[S_COUNT] += 1.0


@jit
def run_core(
    theta0: float,
    omega0: float,
    n: int,
    n_sub: int,
    ts: float,
    p: FloatArray,
    kind: int,
    cp: FloatArray,
    cst: FloatArray,
    pm: FloatArray,
    ref: FloatArray,
    u_open: FloatArray,
    noise: FloatArray,
    noise_std: float,
    q: FloatArray,
    qst: FloatArray,
    umin: float,
    umax: float,
    i_start: int,
    record: bool,
    out: FloatArray,
) -> FloatArray:
    """Run n control samples (n + 1 readings); fill ``out`` if ``record``; return stats."""
    stats = np.zeros(N_STATS)
    stats[S_REF_MIN] = np.inf
    stats[S_REF_MAX] = -np.inf
    dt = ts / n_sub
    theta = theta0
    omega = omega0
    for k in range(n + 1):
        ym, vm = measure(theta, omega, sensor_noise(noise, k, noise_std), q, qst)
        r = ref[k, 0]
        if kind == KIND_OPEN_LOOP:
            u = u_open[k]
        elif kind == KIND_BACKSTEPPING:
            u = backstepping_law(ym, vm, r, ref[k, 1], ref[k, 2], cp[0], pm)
        elif kind == KIND_ADAPTIVE:
            u = adaptive_step(cp, cst, ym, vm, r, ref[k, 1], ref[k, 2], pm, ts)
        else:
            u = pid_step(cp, cst, r, ym, ts)
        ua = min(max(u, umin), umax)
        contact = 1.0 if (theta > p[thesis.I_TMAX] or theta < p[thesis.I_TMIN]) else 0.0
        if record:
            out[k, C_THETA] = theta
            out[k, C_OMEGA] = omega
            out[k, C_THETA_MEAS] = ym
            out[k, C_OMEGA_MEAS] = vm
            out[k, C_U_CMD] = u
            out[k, C_U_APP] = ua
            out[k, C_CONTACT] = contact
        track_error(stats, k, i_start, r, theta)
        stats[S_CONTACT_SAMPLES] += contact
        if k < n:
            stats[S_MAX_ABS_U] = max(stats[S_MAX_ABS_U], abs(ua))
            stats[S_EFFORT] += abs(ua) * ts
            for _ in range(n_sub):
                theta, omega = thesis.rk4_step(theta, omega, ua, dt, p)
            if not (math.isfinite(theta) and math.isfinite(omega)):
                stats[S_DIVERGED] = 1.0
                if record:
                    out[k + 1 :, :] = np.nan
                break
    stats[S_FINAL_THETA] = theta
    return stats


@parallel_jit
def run_batch_states(
    plants: FloatArray,
    x0s: FloatArray,
    n: int,
    n_sub: int,
    ts: float,
    kind: int,
    cp: FloatArray,
    cst0: FloatArray,
    pm: FloatArray,
    ref: FloatArray,
    u_open: FloatArray,
    noise_stds: FloatArray,
    seeds: npt.NDArray[np.int64],
    q: FloatArray,
    umin: float,
    umax: float,
    i_start: int,
) -> FloatArray:
    """Run one closed loop per row of ``plants`` (packed plant vectors) from ``x0s``, in parallel.

    Each variant gets fresh copies of the controller and sensor state and, when
    ``noise_stds[b] > 0``, its own noise stream seeded by ``seeds[b]`` (numba's generator
    is per thread, and seeding it at the start of the iteration makes the stream
    independent of the thread schedule).
    """
    n_var = plants.shape[0]
    stats = np.empty((n_var, N_STATS))
    no_noise = np.empty(0)
    no_out = np.empty((0, N_COLS))
    for b in prange(n_var):
        cst = cst0.copy()
        qst = np.zeros(3)
        if noise_stds[b] > 0.0:
            np.random.seed(seeds[b])  # noqa: NPY002 (numba: per-thread state)
        stats[b, :] = run_core(
            x0s[b, 0],
            x0s[b, 1],
            n,
            n_sub,
            ts,
            plants[b],
            kind,
            cp,
            cst,
            pm,
            ref,
            u_open,
            no_noise,
            noise_stds[b],
            q,
            qst,
            umin,
            umax,
            i_start,
            False,
            no_out,
        )
    return stats
