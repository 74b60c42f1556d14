"""Parameters: frozen, validated, SI. Presets are TOML data files loaded by name."""

from hamlab.params.models import (
    BacksteppingParams,
    BraidGeometry,
    ControllerParams,
    DampingPolynomial,
    InputLimits,
    JointParams,
    MuscleParams,
    PidParams,
    RigParams,
    SensorParams,
    SimulationParams,
    StiffnessPolynomial,
    StopParams,
)
from hamlab.params.presets import available_presets, load_preset

__all__ = [
    "BacksteppingParams",
    "BraidGeometry",
    "ControllerParams",
    "DampingPolynomial",
    "InputLimits",
    "JointParams",
    "MuscleParams",
    "PidParams",
    "RigParams",
    "SensorParams",
    "SimulationParams",
    "StiffnessPolynomial",
    "StopParams",
    "available_presets",
    "load_preset",
]
