"""The thesis plant: eq. (3.12) itself, integrator order, statics, energy, end stops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hamlab.params import RigParams
from hamlab.plant import ThesisPlant
from hamlab.plant import thesis_dynamics as thesis


def test_dynamics_is_equation_3_12(rig: RigParams) -> None:
    """Against (3.12) typed in from the thesis, with K = K_i + K_d, C = C_i + C_d."""
    plant = ThesisPlant(rig)
    j, m = rig.joint, rig.muscle
    Ml, Mf, L, R, r, g = (
        j.load_mass_kg,
        j.forearm_mass_kg,
        j.load_distance_m,
        j.load_disk_radius_m,
        j.muscle_moment_arm_m,
        j.gravity_m_per_s2,
    )
    I = Mf * L**2 / 3 + Ml * R**2 / 2 + Ml * L**2
    rng = np.random.default_rng(1)
    for _ in range(50):
        th, w, U = rng.uniform(-0.7, 0.7), rng.uniform(-3, 3), rng.uniform(-400, 400)
        x, xd = r * math.sin(th), r * w * math.cos(th)
        K = m.stiffness_inflation(x) + m.stiffness_deflation(x)
        C = m.damping_inflation(xd) + m.damping_deflation(xd)
        rhs = (
            -(Ml * g * L + Mf * g * L / 2) * math.sin(math.pi / 4 + th)
            - U * r * math.cos(th)
            - r**2 * C * w * math.cos(th) ** 2
            - r**2 * K * math.sin(th) * math.cos(th)
        )
        assert plant.dynamics(0.0, [th, w], U) == pytest.approx([w, rhs / I], rel=1e-12)


def _rk4_run(plant: ThesisPlant, x0: list[float], u: float, t_end: float, dt: float) -> np.ndarray:
    n = round(t_end / dt)
    th, w = x0
    for _ in range(n):
        th, w = thesis.rk4_step(th, w, u, dt, plant.packed)
    return np.array([th, w])


def test_rk4_converges_at_fourth_order(rig: RigParams) -> None:
    plant = ThesisPlant(rig)
    x0, t_end = [0.3, 0.0], 1.0
    u = plant.equilibrium_input_n(0.0)  # swings about 0°, never reaching the stops
    exact = solve_ivp(
        lambda t, x: plant.dynamics(t, x, u),
        (0, t_end),
        x0,
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
    ).y[:, -1]
    dts = [0.02, 0.01, 0.005, 0.0025]
    errs = [np.linalg.norm(_rk4_run(plant, x0, u, t_end, dt) - exact) for dt in dts]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.3), orders


def test_constant_input_settles_at_the_static_torque_balance(rig: RigParams) -> None:
    plant = ThesisPlant(rig)
    u = -200.0
    plant.reset(state=[0.0, 0.0])
    x = plant.step(u, 30.0)
    assert abs(x[1]) < 1e-8
    th = x[0]
    j, m = rig.joint, rig.muscle
    r = j.muscle_moment_arm_m
    xm = r * math.sin(th)
    K = m.stiffness_inflation(xm) + m.stiffness_deflation(xm)
    torque = (
        -j.gravity_torque_n_m * math.sin(math.pi / 4 + th)
        - u * r * math.cos(th)
        - r**2 * K * math.sin(th) * math.cos(th)
    )
    assert abs(torque) < 1e-8
    assert plant.equilibrium_input_n(th) == pytest.approx(u, rel=1e-8)


def test_passive_energy_never_increases(rig: RigParams) -> None:
    """With U = 0 the arm falls from +40° and rings down, touching the lower stop."""
    plant = ThesisPlant(rig)
    p = plant.packed
    th, w, dt = math.radians(40.0), 0.0, 1e-4
    thetas, omegas = [th], [w]
    for _ in range(40000):
        th, w = thesis.rk4_step(th, w, 0.0, dt, p)
        thetas.append(th)
        omegas.append(w)
    e = plant.energy_j(np.array(thetas), np.array(omegas))
    assert np.min(thetas) < rig.joint.angle_min_rad  # it did hit the stop
    assert np.max(np.diff(e)) < 1e-10 * abs(e[0])
    assert e[-1] < e[0] - 0.5  # and it did dissipate


def test_end_stop_holds_with_finite_force_and_no_clipping(rig: RigParams) -> None:
    plant = ThesisPlant(rig)
    plant.reset(state=[0.5, 0.0])
    x = plant.step(rig.input.input_min_n, 5.0)  # drive hard into the upper stop
    over = x[0] - rig.joint.angle_max_rad
    # Penetration is what the stop's stiffness gives, not zero (no clipping) and small.
    p, u = plant.packed, rig.input.input_min_n
    free_torque = rig.joint.inertia_kg_m2 * (thesis.f2(x[0], 0.0, p) + thesis.g2(x[0], p) * u)
    expected = free_torque / rig.joint.stop.stiffness_n_m_per_rad
    assert over > 0
    assert over == pytest.approx(expected, rel=0.05)
    assert math.degrees(over) < 0.5


def test_to_nlsys_agrees_with_dynamics(rig: RigParams) -> None:
    ct = pytest.importorskip("control")
    plant = ThesisPlant(rig)
    sys = plant.to_nlsys()
    assert isinstance(sys, ct.NonlinearIOSystem)
    x, u = np.array([0.2, -0.5]), np.array([-150.0])
    np.testing.assert_allclose(sys._rhs(0.0, x, u), plant.dynamics(0.0, x, u))
