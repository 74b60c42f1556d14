"""Muscle models: static laws against virtual work, braided geometry, passive element."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hamlab.muscle import (
    NEUTRAL_BRAID_ANGLE_RAD,
    Braid,
    PassiveElement,
    chou_hannaford_force_n,
    contractile_force,
    hanging_mass_dynamics,
    schulte_force_n,
    tondu_lopez_force_n,
)
from hamlab.params import BraidGeometry, RigParams

GEOM = BraidGeometry(rest_length_m=0.127, rest_diameter_m=0.00635, braid_angle_rad=math.radians(25.0))


def test_braid_geometry_is_self_consistent() -> None:
    b = Braid.from_rest(GEOM)
    a0 = GEOM.braid_angle_rad
    assert b.length_m(a0) == pytest.approx(0.127)
    assert b.diameter_m(a0) == pytest.approx(0.00635)
    for L in (0.127, 0.11, 0.095):
        a = float(b.angle_rad(L))
        d = float(b.diameter_m(a))
        assert float(b.volume_m3(L)) == pytest.approx(math.pi * d**2 * L / 4, rel=1e-12)


def test_volume_swallowed_per_mm_matches_the_volume_budget() -> None:
    """MODEL-NOTES §6: D0 = 6.35 mm, 25° braid swallows about 0.26 mL per mm of contraction."""
    b = Braid.from_rest(GEOM)
    ml_per_mm = float(b.volume_per_contraction_m3_per_m(0.127)) * 1e-3 * 1e6
    assert ml_per_mm == pytest.approx(0.26, abs=0.005)


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.1, 0.2, 0.3])
def test_chou_hannaford_is_virtual_work_on_the_braid(eps: float) -> None:
    """F = −P dV/dL, with dV/dL from a central difference of the braid's volume."""
    b = Braid.from_rest(GEOM)
    P = 1.2e6
    L = 0.127 * (1 - eps)
    h = 1e-7
    dVdL = (float(b.volume_m3(L + h)) - float(b.volume_m3(L - h))) / (2 * h)
    f = float(chou_hannaford_force_n(P, eps, GEOM.rest_diameter_m, GEOM.braid_angle_rad))
    assert f == pytest.approx(-P * dVdL, rel=1e-6)


def test_schulte_equals_chou_hannaford_with_the_90_degree_diameter() -> None:
    b = Braid.from_rest(GEOM)
    eps = np.linspace(0, 0.3, 7)
    lam = np.asarray(b.angle_rad(0.127 * (1 - eps)))
    d90 = GEOM.rest_diameter_m / math.sin(GEOM.braid_angle_rad)
    np.testing.assert_allclose(
        schulte_force_n(5e5, lam, d90),
        chou_hannaford_force_n(5e5, eps, GEOM.rest_diameter_m, GEOM.braid_angle_rad),
        rtol=1e-12,
    )


def test_zero_force_at_maximum_contraction() -> None:
    a0 = GEOM.braid_angle_rad
    eps_max = 1 - 1 / (math.sqrt(3) * math.cos(a0))
    assert Braid.from_rest(GEOM).max_contraction == pytest.approx(eps_max)
    assert float(chou_hannaford_force_n(1e6, eps_max, 0.00635, a0)) == pytest.approx(0.0, abs=1e-9)
    # Tondu–Lopez: k rescales the contraction, leaving the force at ε = 0 unchanged.
    assert float(tondu_lopez_force_n(1e6, eps_max / 1.25, 0.00635, a0, 1.25)) == pytest.approx(0.0, abs=1e-9)
    assert float(tondu_lopez_force_n(1e6, 0.0, 0.00635, a0, 1.25)) == pytest.approx(
        float(chou_hannaford_force_n(1e6, 0.0, 0.00635, a0))
    )
    assert pytest.approx(math.radians(54.7356), abs=1e-5) == NEUTRAL_BRAID_ANGLE_RAD


def test_contractile_force_is_never_negative() -> None:
    eps = np.linspace(0, 0.6, 61)
    for law in ("schulte", "chou-hannaford", "tondu-lopez"):
        f = contractile_force(np.full_like(eps, 8e5), eps, GEOM, law)  # type: ignore[arg-type]
        assert np.all(f >= 0)
        assert f[0] > 0 and f[-1] == 0.0
    assert float(contractile_force(-1e5, 0.0, GEOM)) == 0.0  # no pull under suction


def test_passive_switch_and_hanging_mass_equilibrium(rig: RigParams) -> None:
    pe = PassiveElement.from_params(rig.muscle)
    m = rig.muscle
    assert pe.damping_n_s_per_m(0.01, inflating=True) == m.damping_inflation(0.01)
    assert pe.damping_n_s_per_m(0.01, inflating=False) == m.damping_deflation(0.01)
    # Direction decides the phase by default: contracting (v > 0) is inflation.
    v = 0.02
    assert pe.force_n(0.003, v) == pytest.approx(
        -m.damping_inflation(v) * v - m.stiffness_inflation(0.003) * 0.003
    )
    assert pe.force_n(0.003, -v) == pytest.approx(
        m.damping_deflation(-v) * v - m.stiffness_deflation(0.003) * 0.003
    )
    # Eq. (3.4) at rest: K(x) x = F_c − M g.
    mass, x = 0.5, 0.004
    fc = m.stiffness_inflation(x) * x + mass * 9.80665
    dx = hanging_mass_dynamics(0.0, np.array([x, 0.0]), fc, pe, mass)
    assert dx == pytest.approx([0.0, 0.0], abs=1e-12)
