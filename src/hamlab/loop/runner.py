"""The one sample-by-sample loop: read, estimate, check, control, check, write, log.

:func:`run_loop` is public and plain Python: a user's own plant (behind a
:class:`LoopIO`) or controller (a :class:`~hamlab.control.base.Controller` with a
``step``) gets every interlock and monitor. ``hamlab.sim.simulate`` runs it over a
simulated plant with a virtual clock (or, for registered pairs, runs the compiled fast
path assembled from the same parts and checked against this loop); the rig runs it over
a hardware backend with a wall clock.

Per sample k at time t_k, with dt the actual interval since the last sample (the
nominal period at the first):

1. ``reading = io.read(t_k)``;
2. ``measurement = estimator.estimate(reading, dt)``;
3. ``reference = reference.at(t_k)`` (causal: a live source can drive it);
4. ``interlocks.check_measurement``: once tripped, the controller is not called;
5. ``command = controller.step_vector(t_k, measurement, reference, dt)``;
6. ``written = interlocks.command_out(command, ...)``: the command, clipped to the
   output range, or the safe command after a trip;
7. ``io.write(written)``; 8. ``logger.log(...)``; then the clock waits for the next sample.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from hamlab.control.base import Controller
from hamlab.control.estimators import Estimator
from hamlab.control.signals import N_SIGNALS
from hamlab.errors import ConfigError
from hamlab.loop.interlocks import TRIP_CONTROLLER, Interlocks, TripEvent

FloatArray = npt.NDArray[np.float64]


class LoopIO(Protocol):
    """What the loop drives: a simulated plant or a hardware backend."""

    def read(self, t_s: float) -> FloatArray:
        """The sensors' reading at t_s, laid out as :data:`hamlab.control.signals.SIGNAL_NAMES`."""
        ...

    def write(self, command: float) -> None:
        """Apply the command until the next write."""
        ...


class LoopReference(Protocol):
    def at(self, t_s: float) -> FloatArray:
        """(angle, rate, acceleration) at t_s, using nothing later than t_s."""
        ...


class LoopCheck(Protocol):
    """A failed check: its trip code, the offending value, the limit, a detail."""

    @property
    def code(self) -> int: ...
    @property
    def value(self) -> float: ...
    @property
    def limit(self) -> float: ...
    @property
    def detail(self) -> str: ...


class LoopChecks(Protocol):
    """Checks on each reading (:class:`hamlab.loop.host_checks.HostChecks`)."""

    def warm_up(self) -> None: ...

    def check(
        self, t_s: float, reading: FloatArray, last_command: float, reference: FloatArray
    ) -> LoopCheck | None: ...


class LoopLogger(Protocol):
    def log(
        self,
        k: int,
        t_s: float,
        reading: FloatArray,
        measurement: FloatArray,
        reference: FloatArray,
        command: float,
        written: float,
        tripped: bool,
    ) -> None: ...


@dataclass
class LoopOutcome:
    """How a loop ended: samples taken, the trip (if any), the last time."""

    samples: int
    trip: TripEvent | None
    last_t_s: float
    stopped_by: str  # "clock" (the end), "trip", "plant" (diverged or failed), "callback"
    #: A controller's exception that tripped the loop (``controller_errors_trip``).
    error: Exception | None = None


def check_pair(controller: Controller, input_unit: str, measured: Iterable[str], plant_kind: str) -> None:
    """Refuse, in one line, a controller whose output or needs do not fit the plant."""
    unit = controller.output_unit
    if unit is not None and unit != input_unit:
        raise ConfigError(
            f"controller {controller.name!r} ({type(controller).__name__}) outputs {unit} but the "
            f"{plant_kind} plant takes {input_unit}: build the controller for this plant "
            f"(hamlab.control.make_controller(name, params, {plant_kind!r}))"
        )
    missing = [s for s in controller.requires if s not in set(measured) and s != "omega_rad_per_s"]
    if missing:
        raise ConfigError(
            f"controller {controller.name!r} ({type(controller).__name__}) needs {', '.join(missing)}, "
            f"which the {plant_kind} plant does not measure"
        )


def run_loop(
    io: LoopIO,
    controller: Controller,
    estimator: Estimator,
    reference: LoopReference,
    clock: Iterable[float] | Iterable[tuple[float, float]],
    interlocks: Interlocks,
    logger: LoopLogger | None = None,
    *,
    stop_on_trip: bool = False,
    stop_after_trip_s: float = 0.0,
    on_sample: Callable[[int, float], bool | None] | None = None,
    controller_errors_trip: bool = False,
    checks: LoopChecks | None = None,
) -> LoopOutcome:
    """Run the loop until the clock ends (see the module docstring for each sample).

    ``stop_on_trip``: end the loop ``stop_after_trip_s`` after the first trip, the plant's
    safe stop written at every sample until then (the rig does: a category-1 stop's
    controlled phase; 0 ends after the first safe command). A simulation keeps the plant
    running on the safe stop so the result shows what followed. ``on_sample(k, t)`` is
    called after each sample; a true return ends the loop (live sources, e-stops).
    ``controller_errors_trip``: a controller that raises trips the interlocks (the
    exception is kept as :attr:`LoopOutcome.error`) and the safe stop acts, instead of
    the exception leaving the loop. ``checks``: the host-side checks
    (:class:`hamlab.loop.host_checks.HostChecks`) on each reading, before the estimator; a
    failed check latches its trip (the first counts), as an interlock does.
    """
    nominal = controller.sample_period_s
    # Compile (or load) every numba part before the first sample, not during it.
    for part in (controller, estimator, interlocks, checks):
        warm = getattr(part, "warm_up", None)
        if warm is not None:
            warm()
    t_prev: float | None = None
    k = 0
    t = math.nan
    stopped_by = "clock"
    error: Exception | None = None
    detail = ""
    last_written = math.nan
    failed = getattr(io, "failed", None)
    for item in clock:
        if isinstance(item, tuple):  # a virtual clock knows its intervals exactly
            t, dt = item
        else:
            t = item
            dt = nominal if t_prev is None else t - t_prev
        reading = io.read(t)
        if reading.shape != (N_SIGNALS,):
            raise ConfigError(f"io.read() returned shape {reading.shape}, expected ({N_SIGNALS},)")
        ref = reference.at(t)
        if checks is not None and not interlocks.tripped:
            found = checks.check(t, reading, last_written, ref)
            if found is not None:
                interlocks.trip_external(t, found.code, found.value, found.limit)
                detail = detail or found.detail
        measurement = estimator.estimate(reading, dt)
        if interlocks.check_measurement(measurement, t) == 0:
            if controller_errors_trip:
                try:
                    command = controller.step_vector(t, measurement, ref, dt)
                except Exception as exc:
                    error = error or exc
                    interlocks.trip_external(t, TRIP_CONTROLLER)
                    command = math.nan
            else:
                command = controller.step_vector(t, measurement, ref, dt)
        else:
            command = math.nan
        written = interlocks.command_out(command, measurement, t, dt)
        io.write(written)
        last_written = written
        if logger is not None:
            logger.log(k, t, reading, measurement, ref, command, written, interlocks.tripped)
        k += 1
        t_prev = t
        if on_sample is not None and on_sample(k - 1, t):
            stopped_by = "callback"
            break
        if stop_on_trip and interlocks.tripped and t - interlocks.event_time_s() >= stop_after_trip_s - 1e-12:
            stopped_by = "trip"
            break
    else:
        if failed is not None and bool(getattr(io, "failed", False)):
            stopped_by = "plant"
    trip = interlocks.event()
    if trip is not None and detail:
        trip = dataclasses.replace(trip, detail=detail)
    return LoopOutcome(samples=k, trip=trip, last_t_s=t, stopped_by=stopped_by, error=error)
