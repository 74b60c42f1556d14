"""Every registered plant and controller passes the conformance checks."""

from __future__ import annotations

import pytest

from hamlab.conformance import check_controller, check_plant
from hamlab.control import CONTROLLER_NAMES, OpenLoop, make_controller
from hamlab.params import RigParams
from hamlab.plant import ThesisPlant, TwinPlant


@pytest.mark.parametrize("plant_cls", [ThesisPlant, TwinPlant])
def test_plants_conform(rig: RigParams, plant_cls: type) -> None:
    check_plant(plant_cls(rig))


@pytest.mark.parametrize("plant_kind", ["thesis", "twin"])
@pytest.mark.parametrize("name", [*CONTROLLER_NAMES, "open-loop"])
def test_controllers_conform(rig: RigParams, plant_kind: str, name: str) -> None:
    plant = ThesisPlant(rig) if plant_kind == "thesis" else TwinPlant(rig)
    ctrl = (
        OpenLoop(plant.hold_input(plant.initial_state(0.0)), 0.001)
        if name == "open-loop"
        else make_controller(name, rig, plant_kind)
    )
    check_controller(ctrl, plant)
