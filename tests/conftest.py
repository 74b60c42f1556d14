"""Shared fixtures: the thesis rig, an ideal-sensor variant for exact-model checks."""

from __future__ import annotations

import matplotlib
import pytest

matplotlib.use("Agg")

from hamlab import load_preset
from hamlab.params import RigParams


@pytest.fixture(scope="session")
def rig() -> RigParams:
    return load_preset("thesis")


@pytest.fixture(scope="session")
def ideal_rig() -> RigParams:
    """The thesis rig with an ideal sensor: 32-bit angle, true velocity (the exact model)."""
    return load_preset("thesis", sensor={"bits": 32, "velocity": "true"})
