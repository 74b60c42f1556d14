"""The thesis elbow, eq. (3.12) with (3.13): input U (N), state (θ, θ̇).

    I θ̈ = −W sin(π/4 + θ) − U r cos θ − r² C(ẋ) θ̇ cos²θ − r² K(x) sin θ cos θ + τ_stop + τ_ext

with W = (M_l L + M_f L/2) g, x = r sin θ, ẋ = r θ̇ cos θ, K = K_i + K_d, C = C_i + C_d.

Inflation and deflation: in flexion the biceps inflates (K_i, C_i) while the triceps
deflates (K_d, C_d), in extension the roles swap; because both muscles see the same x
in (3.6)–(3.7), the sum entering (3.12) is K_i + K_d either way. The switch therefore
matters per muscle (:mod:`hamlab.muscle.passive`, the rig twin) but not here.

End stops: τ_stop is a stiff one-sided Kelvin–Voigt contact (see ``[joint.stop]`` in the
thesis preset). It acts only past a limit and only pushes the joint back, so forces stay
finite, the state is never clipped, and the contact dissipates energy.

The equations are written once, as scalar numba functions on a packed parameter vector
(:func:`pack`). The simulator's compiled loop calls them directly; the Python API and
the tests call the very same functions (their ``py_func`` is the uncompiled source).

External torque: τ_ext (N m, positive = flexion, i.e. raising θ) is a person's arm or any
other load acting on the joint; it lives in the packed slot :data:`I_TAU_EXT`, zero as
packed, and is set per plant step by the plain loop from a
:class:`~hamlab.sim.torque.TorqueProfile`. It is not part of the thesis model (4.7):
:func:`f2` leaves it out, so a controller's model never "knows" it.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from hamlab._jit import inline_jit, python_version
from hamlab._math import quadratic
from hamlab.params.models import RigParams
from hamlab.plant import joint
from hamlab.plant import safe_stop as ss

FloatArray = npt.NDArray[np.float64]

# Layout of the packed parameter vector.
I_INERTIA, I_W, I_R, I_K0, I_K1, I_K2, I_C0, I_C1, I_C2, I_TMIN, I_TMAX, I_KSTOP, I_CSTOP = range(13)
#: Appended: the external torque on the joint, N m (+ = flexion); 0 as packed.
I_TAU_EXT = 13
N_PACKED = 14


def pack(params: RigParams) -> FloatArray:
    """The plant's parameters as the float64 vector the equations take."""
    j, m = params.joint, params.muscle
    k = np.add(m.stiffness_inflation.coefficients(), m.stiffness_deflation.coefficients())
    c = np.add(m.damping_inflation.coefficients(), m.damping_deflation.coefficients())
    return np.array(
        [
            j.inertia_kg_m2,
            j.gravity_torque_n_m,
            j.muscle_moment_arm_m,
            k[0],
            k[1],
            k[2],
            c[0],
            c[1],
            c[2],
            j.angle_min_rad,
            j.angle_max_rad,
            j.stop.stiffness_n_m_per_rad,
            j.stop.damping_n_m_s_per_rad,
            0.0,  # I_TAU_EXT: no external torque unless a loop sets one
        ],
        dtype=np.float64,
    )


@inline_jit
def f2(x1: float, x2: float, p: FloatArray) -> float:
    """f2(x1, x2) of eq. (4.7): the drift of θ̈, without the end stops."""
    s = math.sin(x1)
    c = math.cos(x1)
    r = p[I_R]
    x = r * s
    v = r * x2 * c
    k = quadratic(x, p[I_K0], p[I_K1], p[I_K2])
    cv = quadratic(v, p[I_C0], p[I_C1], p[I_C2])
    grav = joint.gravity_torque_n_m(s, c, p[I_W])
    return float((grav - r * r * cv * x2 * c * c - r * r * k * s * c) / p[I_INERTIA])


@inline_jit
def g2(x1: float, p: FloatArray) -> float:
    """g2(x1) = −(r/I) cos x1 of eq. (4.8): the input gain of θ̈."""
    return float(-p[I_R] * math.cos(x1) / p[I_INERTIA])


@inline_jit
def stop_torque_n_m(theta: float, omega: float, p: FloatArray) -> float:
    """Torque of the end stops: one-sided spring-damper, only ever pushing back."""
    return float(joint.stop_torque_n_m(theta, omega, p[I_TMIN], p[I_TMAX], p[I_KSTOP], p[I_CSTOP]))


@inline_jit
def acceleration(theta: float, omega: float, u: float, p: FloatArray) -> float:
    """θ̈ of eq. (3.12) plus the end stops and the external torque."""
    tau = stop_torque_n_m(theta, omega, p) + p[I_TAU_EXT]
    return float(f2(theta, omega, p) + g2(theta, p) * u + tau / p[I_INERTIA])


@inline_jit
def rk4_step(theta: float, omega: float, u: float, dt: float, p: FloatArray) -> tuple[float, float]:
    """One classical Runge–Kutta step of length ``dt`` with the input held constant."""
    a1 = acceleration(theta, omega, u, p)
    t2 = theta + 0.5 * dt * omega
    w2 = omega + 0.5 * dt * a1
    a2 = acceleration(t2, w2, u, p)
    t3 = theta + 0.5 * dt * w2
    w3 = omega + 0.5 * dt * a2
    a3 = acceleration(t3, w3, u, p)
    t4 = theta + dt * w3
    w4 = omega + dt * a3
    a4 = acceleration(t4, w4, u, p)
    theta_new = theta + dt / 6.0 * (omega + 2.0 * w2 + 2.0 * w3 + w4)
    omega_new = omega + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return theta_new, omega_new


def dynamics(t_s: float, x: FloatArray, u: float, p: FloatArray) -> FloatArray:
    """``dx/dt`` for state x = (θ, θ̇) in rad, rad/s and input U in N (a pure function)."""
    return np.array([x[1], acceleration(float(x[0]), float(x[1]), float(u), p)])


def energy_j(theta: float | FloatArray, omega: float | FloatArray, p: FloatArray) -> FloatArray:
    """Stored energy: kinetic + gravity + passive springs + end-stop springs (J).

    With U = 0 its time derivative is −r² C(ẋ) cos²θ θ̇² plus the (dissipative) stop
    damping, never positive for a dissipative C.
    """
    th = np.asarray(theta, dtype=float)
    w = np.asarray(omega, dtype=float)
    x = p[I_R] * np.sin(th)
    spring = p[I_K0] * x**2 / 2 + p[I_K1] * x**3 / 3 + p[I_K2] * x**4 / 4
    over = np.maximum(th - p[I_TMAX], 0.0) + np.minimum(th - p[I_TMIN], 0.0)
    stop = 0.5 * p[I_KSTOP] * over**2
    return np.asarray(0.5 * p[I_INERTIA] * w**2 - p[I_W] * np.cos(np.pi / 4 + th) + spring + stop)


_quadratic = python_version(quadratic)


def equilibrium_input_n(theta: float | FloatArray, p: FloatArray) -> FloatArray:
    """The U that holds the joint still at θ: the static torque balance of (3.12).

    0 = −W sin(π/4 + θ) − U r cos θ − r² K(r sin θ) sin θ cos θ + τ_ext
    """
    th = np.asarray(theta, dtype=float)
    r = p[I_R]
    x = r * np.sin(th)
    k = _quadratic(x, p[I_K0], p[I_K1], p[I_K2])
    return np.asarray(
        (p[I_TAU_EXT] - p[I_W] * np.sin(np.pi / 4 + th)) / (r * np.cos(th)) - r * k * np.sin(th)
    )


# -- parts of the sample-by-sample loop (uniform across plants; see hamlab.sim.fastpath) --

N_STATES = 2
#: Plant signals recorded each sample beyond the common ones, and monitor statistics.
EXTRA_NAMES: tuple[str, ...] = ()
MONITOR_NAMES: tuple[str, ...] = ()
N_EXTRA = 0
N_MONITORS = 0


def monitors_init(p: FloatArray) -> FloatArray:
    """The monitor statistics at the start of a run (none: the thesis plant has no chain)."""
    del p
    return np.zeros(max(N_MONITORS, 1))


@inline_jit
def loop_substep(x: FloatArray, u: float, h: float, p: FloatArray, ws: FloatArray) -> None:
    """One RK4 step of length h under the held input, in place on x."""
    th, w = rk4_step(x[0], x[1], u, h, p)
    x[0] = th
    x[1] = w


@inline_jit
def loop_observe(x: FloatArray, p: FloatArray, truth: FloatArray) -> None:
    """The plant's true signals in the loop's layout (angle, rate; no rod, no pressures)."""
    truth[0] = x[0]
    truth[1] = x[1]
    truth[2] = np.nan
    truth[3] = np.nan
    truth[4] = np.nan


@inline_jit
def loop_sample(x: FloatArray, u: float, p: FloatArray, mon: FloatArray, extra: FloatArray) -> float:
    """Monitors at a sample; returns 1.0 while the joint is past an end stop."""
    return 1.0 if (x[0] > p[I_TMAX] or x[0] < p[I_TMIN]) else 0.0


@inline_jit
def loop_hold(x: FloatArray, ts: float, p: FloatArray, mon: FloatArray) -> None:
    """Monitors after a hold interval (nothing for the thesis plant)."""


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
    """The thesis plant's safe stop (category 2, hold; :mod:`hamlab.plant.safe_stop`): the U
    that balances the arm at its last trusted angle, clamped inside the limits, chosen at
    the stop's first sample and held."""
    ss.begin(lim, ist, dt)
    if ist[ss.I_STOP_HOLD] != ist[ss.I_STOP_HOLD]:
        u = ss.preset_choice(lim, ist, u_prev, have_prev)
        if u != u:
            th = ist[ss.I_TRUST_TH]
            if th != th:
                th = 0.0  # nothing trusted yet: the mid angle, where a run starts
            th = min(max(th, lim[ss.L_HOLD_LO]), lim[ss.L_HOLD_HI])
            r = p[I_R]
            k = quadratic(r * math.sin(th), p[I_K0], p[I_K1], p[I_K2])
            u = (p[I_TAU_EXT] - p[I_W] * math.sin(math.pi / 4 + th)) / (r * math.cos(th)) - r * k * math.sin(
                th
            )
        ist[ss.I_STOP_HOLD] = ss.clip_input(lim, u)
    return float(ist[ss.I_STOP_HOLD])


def stop_phase_s(p: FloatArray) -> float:
    """How long the safe stop's controlled phase lasts (s): none, the hold acts at once."""
    del p
    return 0.0
