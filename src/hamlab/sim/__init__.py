"""Closed-loop simulation: references, sensor, compiled loop, results, metrics."""

from hamlab.sim.metrics import TrackingMetrics, tracking_metrics
from hamlab.sim.references import CsvReference, Reference, Sine, Step
from hamlab.sim.result import SimulationResult
from hamlab.sim.sensor import Sensor
from hamlab.sim.simulator import BatchResult, simulate, simulate_batch, thesis_variants

__all__ = [
    "BatchResult",
    "CsvReference",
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
]
