"""Plants: the thesis elbow of eq. (3.12) and the hydraulic rig twin.

Each plant is two modules: ``*_dynamics`` holds its pure equations as numba functions
on a packed parameter vector (what the compiled loop calls), ``*_plant`` the object users
hold (``dynamics(t, x, u)``, a reset/step lifecycle, ``to_nlsys()``).
"""

from __future__ import annotations

from typing import Any

from hamlab.errors import ConfigError
from hamlab.params.models import RigParams
from hamlab.plant.thesis_plant import ThesisPlant
from hamlab.plant.twin_plant import TwinPlant

#: The plants by name (a backend names the model its hardware is).
PLANTS: dict[str, type[Any]] = {"thesis": ThesisPlant, "twin": TwinPlant}


def make_plant(kind: str, params: RigParams | None = None) -> ThesisPlant | TwinPlant:
    """The plant ``kind`` on ``params`` (default the thesis preset)."""
    cls = PLANTS.get(kind)
    if cls is None:
        raise ConfigError(f"plant {kind!r} is unknown; expected one of {', '.join(repr(k) for k in PLANTS)}")
    plant: ThesisPlant | TwinPlant = cls(params)
    return plant


__all__ = ["PLANTS", "ThesisPlant", "TwinPlant", "make_plant"]
