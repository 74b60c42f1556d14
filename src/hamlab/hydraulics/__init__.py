"""The hydraulic actuation chain: linear actuator, rocking arm and cylinders, oil lines."""

from hamlab.hydraulics.actuator import actuator_speed_command, duty_budget_update, seal_friction_n
from hamlab.hydraulics.line import (
    line_compliance_m3_per_pa,
    line_pressure_pa,
    oil_volume_at_zero_gauge_m3,
)

__all__ = [
    "actuator_speed_command",
    "duty_budget_update",
    "line_compliance_m3_per_pa",
    "line_pressure_pa",
    "oil_volume_at_zero_gauge_m3",
    "seal_friction_n",
]
