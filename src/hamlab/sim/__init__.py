"""Closed-loop simulation: references, sensors, the loop over a simulated plant, results."""

from hamlab.plant.variants import thesis_variants, twin_variants
from hamlab.sim.metrics import TrackingMetrics, tracking_metrics
from hamlab.sim.references import CsvReference, LiveReference, Reference, Sine, Step
from hamlab.sim.result import SimulationResult
from hamlab.sim.sensor import Sensor
from hamlab.sim.simulator import BatchResult, LimitWarning, simulate, simulate_batch

__all__ = [
    "BatchResult",
    "CsvReference",
    "LimitWarning",
    "LiveReference",
    "Reference",
    "Sensor",
    "SimulationResult",
    "Sine",
    "Step",
    "TrackingMetrics",
    "simulate",
    "simulate_batch",
    "thesis_variants",
    "tracking_metrics",
    "twin_variants",
]
