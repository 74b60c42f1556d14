"""One record schema: a simulation's signals and a rig run's ``signals.csv`` name the
signals they share alike, each with its unit in the name (issue 20, item 7)."""

from __future__ import annotations

import re

import pytest

from hamlab import load_preset
from hamlab.control.registry import make_controller
from hamlab.control.signals import input_column
from hamlab.plant import make_plant
from hamlab.rig.recorder import COLUMNS, record_columns
from hamlab.sim.references import Sine
from hamlab.sim.simulator import simulate

RIG = load_preset("thesis")
#: Columns that are counts or flags, not quantities (no unit to name).
UNITLESS = {"tripped", "missed", "stop_contact"}
#: The unit suffixes the project's records use (SI, degrees only in the *_deg copies).
UNIT = re.compile(r"_(s|rad|rad_per_s|rad_per_s2|m|pa|v|n|deg|m3|m_per_s)$")


@pytest.mark.parametrize("plant_kind", ["thesis", "twin"])
def test_a_simulation_and_a_rig_run_share_their_columns_names_and_units(plant_kind: str) -> None:
    plant = make_plant(plant_kind, RIG)
    unit = plant.input_unit
    res = simulate(
        plant, make_controller("pid", RIG, plant_kind), Sine(0.2, 0.1), duration_s=0.2, interlocks=True
    )
    sim = set(res.signals())
    rig = record_columns(unit)
    shared = {
        "time_s",
        "reference_rad",
        "reference_rate_rad_per_s",
        "theta_measured_rad",
        "omega_measured_rad_per_s",
        input_column("command", unit),
        input_column("applied", unit),
        "tripped",
    }
    assert shared <= sim and shared <= set(rig), (shared - sim, shared - set(rig))
    # the twin's measured extras are named alike too
    if plant_kind == "twin":
        assert {"rod_position_m", "biceps_pressure_pa", "triceps_pressure_pa"} <= sim & set(rig)
    # every quantity carries its unit
    for name in sim | set(rig):
        assert name in UNITLESS or UNIT.search(name), f"{name}: no unit in the name"
    # the rig's columns keep the loop's positions; only the input columns gain their unit
    assert len(rig) == len(COLUMNS)
    assert [a for a, b in zip(COLUMNS, rig, strict=True) if a != b] == ["command", "written"]


def test_an_input_column_names_its_kind_and_unit() -> None:
    assert input_column("applied", "V") == "input_applied_v"
    assert input_column("command", "N") == "input_command_n"
    with pytest.raises(ValueError, match="'command' or 'applied'"):
        input_column("written", "V")
