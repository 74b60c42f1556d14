"""Parameters of the rig twin: actuator, rocking arm, cylinders, oil lines, pre-charge.

The numbers and the reasoning behind each choice are in the ``[twin]`` tables of the
thesis preset; here are the fields, their units and their physical bounds.
"""

from __future__ import annotations

import math
from typing import Literal, Self

from pydantic import Field, model_validator

from hamlab.params.base import _Params


class ActuatorParams(_Params):
    """The 12 V worm-gear linear actuator (thesis Table 2.1).

    ``input_mode``: ``"voltage"`` (the driver applies a voltage in ±``supply_voltage_v``
    and the rod's speed follows it, as in the thesis's LabVIEW loop) or ``"position"``
    (an actuator with a feedback potentiometer whose driver closes its own proportional
    position loop of gain ``position_gain_per_s``; the command is then a rod position).
    """

    stroke_m: float = Field(gt=0.0)
    no_load_speed_m_per_s: float = Field(gt=0.0)
    dynamic_force_n: float = Field(gt=0.0)
    static_force_n: float = Field(gt=0.0)
    motor_time_constant_s: float = Field(gt=0.0)
    input_mode: Literal["voltage", "position"]
    supply_voltage_v: float = Field(gt=0.0)
    position_gain_per_s: float = Field(gt=0.0)
    duty_cycle: float = Field(gt=0.0, le=1.0)
    duty_period_s: float = Field(gt=0.0)

    @property
    def duty_budget_s(self) -> float:
        """Continuous running time the thermal budget allows from cold."""
        return self.duty_cycle * self.duty_period_s


class RockerParams(_Params):
    """The rocking arm: the actuator and the two cylinders on levers about one pivot."""

    actuator_lever_m: float = Field(gt=0.0)
    cylinder_lever_m: float = Field(gt=0.0)

    @property
    def ratio(self) -> float:
        """Piston travel per unit of actuator travel (both cylinders, opposite senses)."""
        return self.cylinder_lever_m / self.actuator_lever_m


class CylinderParams(_Params):
    """One of the two identical hydraulic cylinders (Table 2.2) and its seal friction."""

    bore_m: float = Field(gt=0.0)
    stroke_m: float = Field(gt=0.0)
    dead_volume_m3: float = Field(ge=0.0)
    seal_coulomb_n: float = Field(ge=0.0)
    seal_viscous_n_s_per_m: float = Field(ge=0.0)
    seal_smoothing_m_per_s: float = Field(gt=0.0)

    @property
    def area_m2(self) -> float:
        return math.pi * self.bore_m**2 / 4.0


class LineParams(_Params):
    """A closed oil line: tubing (Table 2.4), oil, entrained air.

    ``air_fraction`` is the volume fraction of undissolved air at atmospheric pressure;
    it must be positive, since it is what stops a relieved line from reaching an
    unphysical absolute vacuum.
    """

    tube_length_m: float = Field(gt=0.0)
    tube_inner_diameter_m: float = Field(gt=0.0)
    tube_outer_diameter_m: float = Field(gt=0.0)
    tube_modulus_pa: float = Field(gt=0.0)
    oil_bulk_modulus_pa: float = Field(gt=0.0)
    air_fraction: float = Field(gt=0.0, lt=0.5)
    atmospheric_pressure_pa: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _tube(self) -> Self:
        if not self.tube_outer_diameter_m > self.tube_inner_diameter_m:
            raise ValueError(
                f"tube_outer_diameter_m ({self.tube_outer_diameter_m}) must exceed "
                f"tube_inner_diameter_m ({self.tube_inner_diameter_m})"
            )
        return self

    @property
    def tube_volume_m3(self) -> float:
        return math.pi * self.tube_inner_diameter_m**2 / 4.0 * self.tube_length_m

    @property
    def tube_bulk_modulus_pa(self) -> float:
        """Thin-wall tube: dV/V = dp · D / (E t), so β_tube = E t / D."""
        wall = (self.tube_outer_diameter_m - self.tube_inner_diameter_m) / 2.0
        return self.tube_modulus_pa * wall / self.tube_inner_diameter_m


class PrechargeParams(_Params):
    """Line pressures (gauge) set by the hand valves with the arm at the mid angle.

    Without ``biceps_pa`` the biceps pre-charge is the one that holds the load still at
    the mid angle with the actuator at mid stroke (the operator's usual setting).
    """

    triceps_pa: float = Field(ge=0.0)
    biceps_pa: float | None = Field(default=None, ge=0.0)


class TwinPidParams(_Params):
    """PID on the twin: output is the actuator's driver voltage (or rod position)."""

    kp_v_per_rad: float = Field(ge=0.0)
    ki_v_per_rad_s: float = Field(ge=0.0)
    kd_v_s_per_rad: float = Field(ge=0.0)
    derivative_filter_s: float = Field(gt=0.0)
    anti_windup: Literal["clamp", "back-calculation", "none"]
    tracking_time_s: float = Field(gt=0.0)
    sample_period_s: float = Field(gt=0.0, le=1.0)


class CascadeParams(_Params):
    """Backstepping on the twin: U from (4.21), the chain's inverse, an actuator loop."""

    position_gain_v_per_m: float = Field(gt=0.0)


class TwinParams(_Params):
    """The hydraulic actuation chain of the rig (MODEL-NOTES §1, §6)."""

    muscle_law: Literal["chou-hannaford", "tondu-lopez", "schulte"]
    mid_contraction: float = Field(ge=0.0, lt=0.5)
    muscle_wall_m: float = Field(ge=0.0)
    fitting_max_pressure_pa: float = Field(gt=0.0)
    tubing_max_pressure_pa: float = Field(gt=0.0)
    actuator: ActuatorParams
    rocker: RockerParams
    cylinder: CylinderParams
    line: LineParams
    precharge: PrechargeParams
    pid: TwinPidParams
    cascade: CascadeParams

    @property
    def max_pressure_pa(self) -> float:
        """The weakest rating on a line: fittings or tubing."""
        return min(self.fitting_max_pressure_pa, self.tubing_max_pressure_pa)
