"""ADC counts ↔ SI units for the rig's sensors (10-bit ADC, as on the ATmega328P).

The emulator uses these to produce counts from the simulated plant; a host backend uses
the inverse to turn telemetry into angles, rod positions and pressures, and to express
limits in counts for :class:`~hamlab.rig.protocol.Config`.

Examples
--------
>>> s = SensorScaling.from_params(__import__("hamlab").load_preset("thesis"))
>>> round(s.angle_counts(0.0))
512
>>> round(s.counts_to_angle_rad(s.angle_counts(0.5)), 6)
0.5
"""

from __future__ import annotations

from dataclasses import dataclass

from hamlab.errors import ConfigError
from hamlab.params.models import RigParams

ADC_MAX_COUNTS = 1023


@dataclass(frozen=True)
class SensorScaling:
    """Linear sensor models.

    Angle: a potentiometer of ``angle_travel_rad`` across the ADC's full range, the joint's
    mid position (θ = 0) at ``angle_zero_counts``. Rod: a potentiometer spanning the stroke
    from 0 to full scale. Pressure: a 0.5–4.5 V transducer on a 5 V ADC, gauge pressure
    0 to ``pressure_full_scale_pa``.
    """

    angle_travel_rad: float
    rod_stroke_m: float
    angle_zero_counts: float = ADC_MAX_COUNTS / 2
    pressure_full_scale_pa: float = 3.447e6  # 500 psi, a common hydraulic transducer
    pressure_zero_fraction: float = 0.1
    pressure_span_fraction: float = 0.8

    def __post_init__(self) -> None:
        for name in ("angle_travel_rad", "rod_stroke_m", "pressure_full_scale_pa"):
            v = getattr(self, name)
            if not v > 0:
                raise ConfigError(f"sensor scaling {name} = {v!r} must be > 0")

    @classmethod
    def from_params(cls, params: RigParams) -> SensorScaling:
        return cls(angle_travel_rad=params.sensor.travel_rad, rod_stroke_m=params.twin.actuator.stroke_m)

    @staticmethod
    def _clip(c: float) -> float:
        return min(max(c, 0.0), float(ADC_MAX_COUNTS))

    def angle_counts(self, theta_rad: float) -> float:
        return self._clip(self.angle_zero_counts + theta_rad / self.angle_travel_rad * ADC_MAX_COUNTS)

    def counts_to_angle_rad(self, counts: float) -> float:
        return (counts - self.angle_zero_counts) * self.angle_travel_rad / ADC_MAX_COUNTS

    def rod_counts(self, rod_position_m: float) -> float:
        return self._clip(rod_position_m / self.rod_stroke_m * ADC_MAX_COUNTS)

    def counts_to_rod_m(self, counts: float) -> float:
        return counts * self.rod_stroke_m / ADC_MAX_COUNTS

    def pressure_counts(self, pressure_pa: float) -> float:
        frac = (
            self.pressure_zero_fraction
            + self.pressure_span_fraction * pressure_pa / self.pressure_full_scale_pa
        )
        return self._clip(frac * ADC_MAX_COUNTS)

    def counts_to_pressure_pa(self, counts: float) -> float:
        frac = counts / ADC_MAX_COUNTS
        return (
            (frac - self.pressure_zero_fraction) / self.pressure_span_fraction * self.pressure_full_scale_pa
        )
