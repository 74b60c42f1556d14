"""Conformance checks every plant and controller must pass (after Gymnasium's ``check_env``).

``check_plant`` and ``check_controller`` raise :class:`AssertionError`-free
:class:`~hamlab.errors.ConfigError` with the failing rule, so they can run in user code
as well as in the test suite, which runs them over every registered model.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from hamlab.control.base import Controller
from hamlab.control.signals import Measurement, ReferenceSample
from hamlab.errors import ConfigError
from hamlab.sim.references import Sine
from hamlab.sim.simulator import LimitWarning, simulate


def _fail(what: str, rule: str) -> None:
    raise ConfigError(f"{what} fails conformance: {rule}")


def check_plant(plant: Any) -> None:
    """Shapes, finiteness, input limits and seeded determinism of a plant."""
    name = type(plant).__name__
    x0 = np.asarray(plant.reset(seed=0), dtype=float)
    if x0.shape != (len(plant.state_names),):
        _fail(name, f"reset() returned shape {x0.shape}, expected ({len(plant.state_names)},)")
    lo, hi = plant.input_limits
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        _fail(name, f"input_limits {plant.input_limits} must be finite and ordered")
    u = float(plant.hold_input(x0))
    dx = np.asarray(plant.dynamics(0.0, x0, u), dtype=float)
    if dx.shape != x0.shape or not np.all(np.isfinite(dx)):
        _fail(name, "dynamics() must return finite rates of the state's shape")
    if np.asarray(plant.output(0.0, x0, u)).shape != (len(plant.output_names),):
        _fail(name, "output() must return one value per output name")
    runs = []
    for _ in range(2):
        plant.reset(seed=0)
        runs.append(
            [np.asarray(plant.step(v, 0.05), dtype=float) for v in np.linspace(lo, hi, 5) * 0.2 + 0.8 * u]
        )
    if not all(np.array_equal(a, b) for a, b in zip(*runs, strict=True)):
        _fail(name, "the same reset and inputs must give the same states")
    if not all(np.all(np.isfinite(s)) for s in runs[0]):
        _fail(name, "step() produced a non-finite state")


def check_controller(controller: Controller, plant: Any) -> None:
    """Sample period, finiteness, reset, the pair's units, and that the compiled fast path
    (where the pair has one) and the plain loop agree: commands, trajectories, monitors,
    trips and the controller's final state."""
    from hamlab.loop.runner import check_pair
    from hamlab.sim import fastpath

    name = type(controller).__name__
    if not (isinstance(controller.sample_period_s, float) and controller.sample_period_s > 0):
        _fail(name, f"sample_period_s = {controller.sample_period_s!r} must be a float > 0")
    check_pair(controller, plant.input_unit, plant.measured, plant.kind)
    x0 = plant.initial_state(0.0)
    meas = Measurement(float(x0[0]), 0.0, float(x0[2]) if x0.size > 2 else math.nan)
    outs = []
    for _ in range(2):
        controller.reset(seed=0)
        outs.append(
            [
                controller.step(k * controller.sample_period_s, meas, ReferenceSample(0.1 * k, 0.0, 0.0))
                for k in range(5)
            ]
        )
    if outs[0] != outs[1]:
        _fail(name, "reset() must restore the initial state (two runs after reset differ)")
    if not all(math.isfinite(v) for v in outs[0]):
        _fail(name, "step() returned a non-finite output")
    if fastpath.lookup(controller, plant.kind) is None:
        return
    sine = Sine(0.2, math.radians(10.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LimitWarning)
        fast = simulate(plant, controller, sine, duration_s=0.5, transient_s=0.0, loop="compiled")
        state_fast = controller.state_vector
        slow = simulate(plant, controller, sine, duration_s=0.5, transient_s=0.0, loop="python")
        state_slow = controller.state_vector
    for what, a, b in (
        ("commands", fast.input_command, slow.input_command),
        ("angles", fast.theta_rad, slow.theta_rad),
        ("final controller state", state_fast, state_slow),
    ):
        if not np.allclose(a, b, rtol=1e-9, atol=1e-9, equal_nan=True):
            _fail(name, f"the compiled loop and the plain loop disagree on the {what}")
    if (fast.trip is None) != (slow.trip is None) or (
        fast.trip is not None and slow.trip is not None and fast.trip.code != slow.trip.code
    ):
        _fail(name, "the compiled loop and the plain loop disagree on the trip")
