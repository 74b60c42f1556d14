"""Parameters and presets: the thesis numbers, the unit choice for K, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hamlab import ConfigError, load_preset
from hamlab.params import DampingPolynomial, RigParams, available_presets
from hamlab.plant import ThesisPlant

INCH_M = 0.0254  # the thesis rig was designed in inches and pounds-force
LBF_PER_IN_TO_N_PER_M = 4.4482216152605 / INCH_M


def test_thesis_numbers_and_derived_quantities(rig: RigParams) -> None:
    j = rig.joint
    assert (j.load_distance_m, j.load_disk_radius_m, j.muscle_moment_arm_m) == (
        0.2032,
        0.0508,
        0.0127,
    )
    assert (j.forearm_mass_kg, j.load_mass_kg) == (0.1814, 1.2247)
    # MODEL-NOTES §4: I ≈ 0.0547 kg m², gravity torque peaks near 2.6 N m.
    assert j.inertia_kg_m2 == pytest.approx(
        0.1814 * 0.2032**2 / 3 + 1.2247 * 0.0508**2 / 2 + 1.2247 * 0.2032**2
    )
    assert j.inertia_kg_m2 == pytest.approx(0.0547, abs=1e-4)
    assert j.gravity_torque_n_m == pytest.approx(2.62, abs=0.01)
    assert math.degrees(j.angle_max_rad) == pytest.approx(45.0)
    assert math.degrees(rig.sensor.travel_rad) == pytest.approx(250.0)
    assert rig.controller.backstepping.gain == 10.0
    assert "thesis" in available_presets()


def test_stiffness_si_coefficients_are_the_thesis_fit_in_inches_and_lbf(rig: RigParams) -> None:
    """K_i(x) = 0.8614 x² − 2.483 x + 3.1702 with x in in and K in lbf/in (preset choice)."""
    k = rig.muscle.stiffness_inflation
    for x_in in np.linspace(0.0, 1.0, 11):
        thesis_lbf_per_in = 0.8614 * x_in**2 - 2.483 * x_in + 3.1702
        assert k(x_in * INCH_M) == pytest.approx(thesis_lbf_per_in * LBF_PER_IN_TO_N_PER_M, rel=1e-12)


def test_consequences_of_the_unit_choice(rig: RigParams) -> None:
    """What the simulations rely on: K > 0, passive torque a small correction to gravity,
    and the input limits large enough to hold the load anywhere in the workspace."""
    plant = ThesisPlant(rig)
    theta = np.linspace(rig.joint.angle_min_rad, rig.joint.angle_max_rad, 181)
    r = rig.joint.muscle_moment_arm_m
    x = r * np.sin(theta)
    k_sum = np.array([rig.muscle.stiffness_inflation(v) + rig.muscle.stiffness_deflation(v) for v in x])
    assert np.all(k_sum > 0)
    spring_torque = r**2 * k_sum * np.sin(theta) * np.cos(theta)
    assert np.max(np.abs(spring_torque)) < 0.06 * rig.joint.gravity_torque_n_m
    hold = np.array([plant.equilibrium_input_n(float(t)) for t in theta])
    assert np.all(hold > rig.input.input_min_n) and np.all(hold < rig.input.input_max_n)
    # MODEL-NOTES §4: U must reach roughly 290 N at +45°.
    assert abs(hold[-1]) == pytest.approx(290, rel=0.05)


def test_damper_must_dissipate() -> None:
    DampingPolynomial(b0_n_s_per_m=1.0, b1_n_s2_per_m2=2.0, b2_n_s3_per_m3=1.0)  # C = (1+v)² >= 0
    with pytest.raises(ValueError, match="dissipates"):
        DampingPolynomial(b0_n_s_per_m=1.0, b1_n_s2_per_m2=2.1, b2_n_s3_per_m3=1.0)


def test_params_are_frozen(rig: RigParams) -> None:
    with pytest.raises(ValueError, match="frozen"):
        rig.joint.load_mass_kg = 3.0  # type: ignore[misc]
    assert rig.joint.replace(load_mass_kg=2.0).load_mass_kg == 2.0


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            {"joint": {"load_mass_kg": -1.0}},
            r"field 'joint\.load_mass_kg' = -1\.0 is invalid: .*greater than or equal to 0",
        ),
        (
            {"joint": {"load_mass_kg": "heavy"}},
            r"field 'joint\.load_mass_kg' = 'heavy' is invalid: .*valid number",
        ),
        ({"joint": {"lod_mass_kg": 1.0}}, r"unknown field 'joint\.lod_mass_kg'"),
        (
            {"controller": {"backstepping": {"gain": 1.0}}},
            r"field 'controller\.backstepping\.gain' = 1\.0 is invalid: .*greater than 1",
        ),
        ({"sensor": {"bits": 0}}, r"field 'sensor\.bits' = 0 is invalid"),
        (
            {"sensor": {"velocity": "magic"}},
            r"field 'sensor\.velocity' = 'magic' is invalid: .*'true' or 'difference'",
        ),
        (
            {"joint": {"angle_min_rad": 0.5, "angle_max_rad": 0.1}},
            r"angle_min_rad \(0\.5\) must be < angle_max_rad",
        ),
        ({"joint": {"stop": {"stiffness_n_m_per_rad": 1e7}}}, r"too stiff"),
        ({"muscle": {"stiffness_inflation": {"a0_n_per_m": -600.0}}}, r"K\(x\) must be > 0"),
        ({"joint": {"gravity_m_per_s2": float("nan")}}, r"gravity_m_per_s2"),
    ],
)
def test_bad_preset_fields_give_one_line_naming_the_field(overrides: dict, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected) as info:
        load_preset("thesis", **overrides)
    assert "\n" not in str(info.value)


def test_user_toml_overrides_a_subset(tmp_path: Path) -> None:
    f = tmp_path / "heavy.toml"
    f.write_text("[joint]\nload_mass_kg = 1.6\n\n[controller.backstepping]\ngain = 20.0\n")
    rig = load_preset(f)
    assert rig.name == "heavy"
    assert rig.joint.load_mass_kg == 1.6
    assert rig.controller.backstepping.gain == 20.0
    assert rig.joint.forearm_mass_kg == 0.1814  # untouched fields keep the thesis values


def test_user_toml_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[joint\nload_mass_kg = 1")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_preset(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('extends = "nonexistent"\n')
    with pytest.raises(ConfigError, match="'nonexistent' is not a built-in preset"):
        load_preset(wrong)
    with pytest.raises(ConfigError, match="does not exist"):
        load_preset(tmp_path / "missing.toml")
