"""The host-side checks (hamlab.loop.host_checks) on simulated plants in virtual time.

Each run is the loop's sample sequence written out (read, check, estimate, control,
clip, write, advance) over :class:`~hamlab.sim.sim_io.SimulatedIO`, with faults injected
into the reading (stuck, spike, NaN), the plant (a stalled actuator: the plant gets 0 V
whatever was written) or the oil (a leak). Faults are judged against the plant's true
state, not the sensors.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import pytest

from hamlab import load_preset
from hamlab.control import make_controller
from hamlab.control.estimators import estimator_for
from hamlab.control.signals import M_THETA, Measurement, ReferenceSample
from hamlab.errors import ConfigError
from hamlab.hydraulics import actuator
from hamlab.hydraulics.line import line_pressure_pa
from hamlab.loop import interlocks as il
from hamlab.loop.host_checks import HostChecks, HostCheckSettings, Trip, observer_gains
from hamlab.params import RigParams
from hamlab.plant import ThesisPlant, TwinPlant
from hamlab.plant import thesis_dynamics as td
from hamlab.plant import twin_dynamics as tm
from hamlab.sim.references import Reference, Sine, Step
from hamlab.sim.sim_io import SimulatedIO

PARAMS = load_preset("thesis")
SINE = Sine(0.1, math.radians(20.0))  # the shipped sine-0.1hz
STEP = Step(math.radians(10.0), 1.0)  # the shipped step: 10° at 1 s, held
CONTROLLERS = ("backstepping", "pid", "sliding_mode")
SPIKE_RAD = math.radians(30.0)
LEAK_M3_PER_S = 0.1e-6
DEFAULTS = HostCheckSettings()
RESIDUAL = DEFAULTS.model_residual_rad


def _plant(kind: str, params: RigParams = PARAMS) -> Any:
    return ThesisPlant(params) if kind == "thesis" else TwinPlant(params)


@dataclass
class Run:
    trip: Trip | None = None
    t_trip: float = math.nan
    times: list[float] = field(default_factory=list)
    truth: list[float] = field(default_factory=list)  # the true angle at each reading
    frozen: float = math.nan  # the stuck reading

    @property
    def code(self) -> int | None:
        return None if self.trip is None else self.trip.code

    def after(self, t0: float) -> np.ndarray:
        """The true angle's distance from the frozen reading from t0 until the trip (the
        samples before the one that trips)."""
        t, x = np.asarray(self.times), np.asarray(self.truth)
        keep = t >= t0 - 1e-12
        if self.trip is not None:
            keep &= t < self.t_trip - 1e-12
        return np.asarray(np.abs(x[keep] - self.frozen))


def _leak(io: SimulatedIO, dt: float) -> None:
    """The biceps line loses oil: its pressure becomes the one that holds the new mass."""
    x, p = io.x, io.p
    oil_b, _ = tm.oil_volumes_at_zero_gauge_m3(x, p)
    vb, _ = tm.motion_volumes_m3(x[0], x[2], p)
    x[4] = line_pressure_pa(
        vb,
        oil_b - LEAK_M3_PER_S * dt,
        p[tm.I_VTUBE],
        p[tm.I_BETAT],
        p[tm.I_BETAO],
        p[tm.I_VAIR0],
        p[tm.I_PATM],
        x[4],
    )


def _run(
    kind: str,
    controller: str,
    reference: Reference,
    *,
    duration_s: float = 20.0,
    fault: str | None = None,
    fault_t_s: float = 0.0,
    period_s: float | None = None,
    settings: HostCheckSettings = DEFAULTS,
    truth: Any = None,
    on_checks: Callable[[HostChecks], None] | None = None,
) -> Run:
    """One run until the first trip (or the end). ``truth``: the plant that moves (default
    the one the checks and the controller are built for)."""
    plant = _plant(kind)
    real = plant if truth is None else truth
    ctrl = make_controller(controller, PARAMS, kind)
    if period_s is not None:
        ctrl.update(sample_period_s=period_s)
    T = ctrl.sample_period_s
    est = estimator_for(PARAMS.sensor)
    est.reset()
    est.at_interval(T)
    r0 = reference.at(0.0)
    x0 = plant.initial_state(float(r0[0]))
    io = SimulatedIO(real, x0, sensor=PARAMS.sensor)
    ctrl.reset(seed=0)
    ctrl.bumpless_start(plant.hold_input(x0), Measurement(float(x0[0]), float(x0[1])), ReferenceSample(*r0))
    checks = HostChecks(plant, settings, T)
    if on_checks is not None:
        on_checks(checks)
    checks.warm_up()
    lo, hi = plant.input_limits
    run = Run()
    u_last = math.nan
    nan_left = 10
    spiked = False
    for k in range(round(duration_s / T) + 1):
        t = k * T
        on = fault is not None and t >= fault_t_s - 1e-12
        reading = io.read(t)
        if on and fault == "stuck":
            if run.frozen != run.frozen:
                run.frozen = float(reading[M_THETA])
            reading[M_THETA] = run.frozen
        elif on and fault == "spike" and not spiked:
            spiked = True
            reading[M_THETA] += SPIKE_RAD
        elif on and fault == "nan" and nan_left > 0:
            nan_left -= 1
            reading[M_THETA] = math.nan
        ref = reference.at(t)
        run.times.append(t)
        run.truth.append(float(io.x[0]))
        trip = checks.check(t, reading, u_last, ref)
        if trip is not None:
            run.trip, run.t_trip = trip, t
            return run
        if math.isfinite(reading[M_THETA]):
            u = min(max(ctrl.step_vector(t, est.estimate(reading, T), ref, T), lo), hi)
        else:  # the interlocks' trip on a non-finite angle: the last command held here
            u = u_last
        io.write(u)
        if on and fault == "stall":
            io.command = 0.0  # the motor does not answer (the worm gear holds the rod)
        if on and fault == "leak":
            _leak(io, T)
        assert io.advance(T)
        u_last = u
    return run


# -- settings ---------------------------------------------------------------------------


def test_settings_keep_the_runner_defaults_and_validate() -> None:
    s = HostCheckSettings()
    assert s.frozen_rod_travel_m == 0.001
    assert s.max_angle_rate_rad_per_s == pytest.approx(math.radians(2000.0))
    assert s.frozen_pressure_change_pa == 2.0e5
    assert s.stall_command_fraction == 0.05
    assert s.stall_time_s == 0.2
    assert s.max_tracking_error_rad == pytest.approx(math.radians(10.0))
    assert s.max_oil_change_m3 == 0.02e-6
    with pytest.raises(ConfigError, match=r"stall_time_s = 0"):
        HostCheckSettings(stall_time_s=0)
    with pytest.raises(ConfigError, match=r"model_residual_rad = nan"):
        HostCheckSettings(model_residual_rad=math.nan)
    with pytest.raises(ConfigError, match=r"stall_travel_fraction = 1.5 must lie in \(0, 1\)"):
        HostCheckSettings(stall_travel_fraction=1.5)
    HostCheckSettings(model_residual_rad=math.inf)  # a check turned off
    with pytest.raises(ConfigError, match="period_s"):
        HostChecks(ThesisPlant(PARAMS), s, 0.0)


def test_observer_gains_place_three_poles_at_any_rate() -> None:
    """(I − K H) F of the constant-acceleration model has its three eigenvalues at
    exp(−2π f dt), so the observer is the same continuous-time filter at every rate."""
    for dt in (2e-4, 1e-3, 2e-2, 0.5):
        k = np.array(observer_gains(dt, 5.0))
        f = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        a = (np.eye(3) - np.outer(k, [1.0, 0.0, 0.0])) @ f
        r = math.exp(-2 * math.pi * 5.0 * dt)
        assert np.allclose(np.poly(a), np.poly([r, r, r]), atol=1e-9)


# -- clean runs -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["thesis", "twin"])
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("reference", [SINE, STEP], ids=["sine", "step"])
def test_clean_runs_do_not_trip(kind: str, controller: str, reference: Reference) -> None:
    """20 s of the shipped sine and step trip nothing: the step's 10° jump is allowed for
    (it tripped the thesis plant on tracking, 10.004° against 10°), and sliding mode's
    chatter on the twin is no stall (the mean |command| check tripped it)."""
    run = _run(kind, controller, reference)
    assert run.trip is None, run.trip


@pytest.mark.parametrize("kind", ["thesis", "twin"])
@pytest.mark.parametrize(("period_s", "duration_s"), [(2e-4, 3.0), (5e-3, 10.0), (2e-2, 10.0)])
def test_clean_runs_do_not_trip_at_other_rates(kind: str, period_s: float, duration_s: float) -> None:
    """Nothing assumes 1 kHz: 5 kHz, 200 Hz and 50 Hz runs are clean too (at 50 Hz sliding
    mode on the twin is a ±12 V limit cycle: still no stall)."""
    for controller in ("pid", "sliding_mode"):
        for reference in (SINE, STEP):
            run = _run(kind, controller, reference, duration_s=duration_s, period_s=period_s)
            assert run.trip is None, (controller, reference.describe(), run.trip)


def test_chatter_is_not_a_stall_and_a_held_command_is() -> None:
    """±12 V alternating every sample asks the rod for nothing on average: no trip with the
    rod still (the mean |command| was 100 % of the range: the old check tripped). A steady
    3 V (25 % of full speed) with the rod still trips as soon as its travel counts."""
    plant = TwinPlant(PARAMS)
    reading = np.array([0.0, math.nan, 0.038, 5e5, 5e5])  # no load on the rod
    for commands, expect in (((12.0, -12.0), None), ((3.0, 3.0), il.TRIP_ACTUATOR_STALL)):
        checks = HostChecks(plant, DEFAULTS, 1e-3)
        trips = []
        for k in range(1000):
            r = reading.copy()
            r[M_THETA] += 1e-5 * (k % 2)  # a live angle (not frozen)
            trip = checks.check(k * 1e-3, r, commands[k % 2], np.zeros(3))
            if trip is not None:
                trips.append((k, trip))
        if expect is None:
            assert trips == []
        else:
            k, trip = trips[0]
            assert trip.code == expect
            # 5 % of full speed over 0.2 s needs 0.2 × 0.05 / 0.25 = 0.04 s of 25 %, and
            # the motor's 20 ms lag
            assert 0.055 <= k * 1e-3 <= 0.065


def test_a_rod_at_the_end_of_its_stroke_is_not_stalled() -> None:
    plant = TwinPlant(PARAMS)
    stroke = PARAMS.twin.actuator.stroke_m
    checks = HostChecks(plant, DEFAULTS, 1e-3)
    for k in range(1000):
        r = np.array([1e-5 * (k % 2), math.nan, stroke, 1.17e6, 5e4])
        assert checks.check(k * 1e-3, r, 12.0, np.zeros(3)) is None


def _tracking_trip(angle_at: Callable[[float], float], reference: Reference, duration_s: float) -> float:
    """When tracking trips on readings ``angle_at(t)`` (no commands: only the spike and
    tracking checks can act); NaN if it does not."""
    checks = HostChecks(ThesisPlant(PARAMS), DEFAULTS, 1e-3)
    reading = np.full(5, math.nan)
    for k in range(round(duration_s / 1e-3) + 1):
        t = k * 1e-3
        reading[M_THETA] = angle_at(t)
        trip = checks.check(t, reading, math.nan, reference.at(t))
        if trip is not None:
            assert trip.code == il.TRIP_TRACKING, trip
            return t
    return math.nan


def test_tracking_allows_for_a_step_and_catches_a_joint_that_does_not_follow() -> None:
    """A 10° step that the joint first answers 0.004° the wrong way (the 10.004° error that
    tripped every run of the shipped step) and then follows as slowly as the slowest law
    (time constant 1.25 s) trips nothing. A 12° step never followed trips once the
    allowance for its jump (12° less what 60°/s covers in a sample) has decayed to the 2°
    beyond the limit: 2 s × ln(11.94 / 2) = 3.57 s after the step."""
    wrong_way = math.radians(-0.004)

    def follows(t: float) -> float:
        if t < 1.0:
            return 0.0
        if t < 1.02:
            return wrong_way
        return math.radians(10.0) * (1.0 - math.exp(-(t - 1.02) / 1.25)) + 1e-7 * (round(t * 1e3) % 2)

    assert math.isnan(_tracking_trip(follows, STEP, 20.0))
    jump = math.radians(12.0) - DEFAULTS.tracking_followable_rate_rad_per_s * 1e-3
    expected = 1.0 + DEFAULTS.tracking_settle_s * math.log(jump / math.radians(2.0))
    t = _tracking_trip(lambda t: 1e-7 * (round(t * 1e3) % 2), Step(math.radians(12.0), 1.0), 10.0)
    assert t == pytest.approx(expected, abs=2e-3)


# -- a stuck angle sensor ---------------------------------------------------------------


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("fault_t_s", [0.0, 2.5, 5.0, 7.3])
def test_stuck_sensor_on_the_thesis_plant_is_caught_by_the_model(controller: str, fault_t_s: float) -> None:
    """Angle only, no rod: the model's residual trips, and until it does the true joint
    stays within ``model_residual_rad`` (+ 1 %) of the frozen reading, wherever the sine
    is when the reading sticks (0 and 5 s: mid-sine at 12.6°/s; 2.5 s: its peak, where it
    asks for least; 7.3 s: on the way down). It used to reach the end stop (45.6°)."""
    run = _run("thesis", controller, SINE, duration_s=fault_t_s + 2.0, fault="stuck", fault_t_s=fault_t_s)
    assert run.code == il.TRIP_MODEL_RESIDUAL, run.trip
    assert run.t_trip - fault_t_s <= 1.0  # measured: 0.04 to 0.86 s (PID at the peak)
    assert run.after(fault_t_s).max() <= 1.01 * RESIDUAL


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("fault_t_s", [0.0, 0.5])
def test_stuck_sensor_on_a_held_reference_is_caught_once_the_step_asks(
    controller: str, fault_t_s: float
) -> None:
    """Stuck before the step: nothing to see while the reference holds (the joint holds);
    the step asks for motion at 1 s and the model trips within 0.2 s of it."""
    run = _run("thesis", controller, STEP, duration_s=3.0, fault="stuck", fault_t_s=fault_t_s)
    assert run.code == il.TRIP_MODEL_RESIDUAL, run.trip
    assert 1.0 < run.t_trip <= 1.2  # measured: 0.04 to 0.16 s after the step
    assert run.after(fault_t_s).max() <= 1.01 * RESIDUAL


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_stuck_sensor_after_the_step_settles_is_harmless_until_it_is_seen(controller: str) -> None:
    """Stuck at 6 s, with the step settled: the joint may drift (PID's integrator winds on
    the frozen error) but never farther than the residual from the reading untripped."""
    run = _run("thesis", controller, STEP, duration_s=20.0, fault="stuck", fault_t_s=6.0)
    assert run.code in (None, il.TRIP_MODEL_RESIDUAL)
    assert run.after(6.0).max() <= 1.01 * RESIDUAL


@pytest.mark.parametrize("alpha_deg_s2", [5.0, 10.0, 20.0])
@pytest.mark.parametrize("period_s", [2e-4, 1e-3, 2e-2])
def test_detection_time_for_a_commanded_acceleration(alpha_deg_s2: float, period_s: float) -> None:
    """The docstring's promise: a joint at rest whose reading is stuck, commanded from
    0.5 s on to accelerate at α (the command that gives the model θ̈ = α), trips after
    √(2 model_residual_rad / α) (0.45 s at 10°/s²), plus at most three periods, at any rate."""
    plant = ThesisPlant(PARAMS)
    p = plant.packed
    io = SimulatedIO(plant, plant.initial_state(0.0), sensor=PARAMS.sensor)
    checks = HostChecks(plant, DEFAULTS, period_s)
    checks.warm_up()
    alpha = math.radians(alpha_deg_s2)
    frozen = float(io.read(0.0)[M_THETA])
    u_last, t_on = math.nan, 0.5
    trip, t = None, 0.0
    for k in range(round(2.0 / period_s)):
        t = k * period_s
        reading = io.read(t)
        reading[M_THETA] = frozen
        trip = checks.check(t, reading, u_last, np.zeros(3))
        if trip is not None:
            break
        th, w = io.x
        if t < t_on - 1e-12:
            u = plant.hold_input(io.x)
        else:  # θ̈ is affine in U
            a0, a1 = td.acceleration(th, w, 0.0, p), td.acceleration(th, w, 1.0, p)
            u = (alpha - a0) / (a1 - a0)
        io.write(u)
        io.advance(period_s)
        u_last = u
    assert trip is not None and trip.code == il.TRIP_MODEL_RESIDUAL
    expected = math.sqrt(2.0 * RESIDUAL / alpha)
    assert expected <= t - t_on <= expected + 3 * period_s


@pytest.mark.parametrize("controller", ["pid", "sliding_mode"])
@pytest.mark.parametrize("fault_t_s", [2.5, 5.0])
def test_tracking_still_catches_a_stuck_sensor_on_the_sine(controller: str, fault_t_s: float) -> None:
    """With the model residual off, the thesis's ±20° sine still trips a stuck sensor on
    tracking (the reference leaves the frozen reading by 10°)."""
    off = HostCheckSettings(model_residual_rad=math.inf)
    run = _run(
        "thesis",
        controller,
        SINE,
        duration_s=fault_t_s + 6.0,
        fault="stuck",
        fault_t_s=fault_t_s,
        settings=off,
    )
    assert run.code == il.TRIP_TRACKING, run.trip


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("fault_t_s", [0.0, 5.0])
def test_stuck_sensor_on_the_twin(controller: str, fault_t_s: float) -> None:
    """The rod and the lines reveal a stuck angle on the twin (the frozen check), or the
    law hardly moves the joint (twin backstepping: 0.2°) and tracking catches it."""
    run = _run("twin", controller, SINE, duration_s=fault_t_s + 3.0, fault="stuck", fault_t_s=fault_t_s)
    assert run.code in (il.TRIP_FROZEN_SENSOR, il.TRIP_TRACKING), run.trip
    assert run.after(fault_t_s).max() <= math.radians(0.7)


@pytest.mark.parametrize(
    ("controller", "expect"),
    [("backstepping", None), ("pid", il.TRIP_FROZEN_SENSOR), ("sliding_mode", il.TRIP_FROZEN_SENSOR)],
)
def test_stuck_sensor_on_the_twin_on_a_held_reference(controller: str, expect: int | None) -> None:
    """Stuck at 0.5 s: PID and sliding mode move the rod for the step at 1 s and trip
    within 0.1 s of it. Twin backstepping asks the rod for little from a frozen angle
    (its outer law's gain is 43 N/rad): the joint stays within 0.2° of the reading and
    nothing trips (undetectable while harmless)."""
    run = _run("twin", controller, STEP, duration_s=5.0, fault="stuck", fault_t_s=0.5)
    assert run.code == expect, run.trip
    if expect is not None:
        assert 1.0 < run.t_trip <= 1.1
    assert run.after(0.5).max() <= math.radians(0.2 if expect is None else 0.5)


def test_the_model_absorbs_model_error_and_unknown_loads() -> None:
    """The plant is not its model: gravity, stiffness, damping or inertia 20 % off, or an
    unknown 0.05 N m load (50°/s² for the bare model): the observer's load estimate keeps
    the model on the readings, and legitimately frozen stretches (the held step's 19 s)
    trip nothing."""
    edits = {
        "W": [td.I_W],
        "K": [td.I_K0, td.I_K1, td.I_K2],
        "C": [td.I_C0, td.I_C1, td.I_C2],
        "I": [td.I_INERTIA],
    }
    for name, slots in edits.items():
        for factor in (0.8, 1.2):
            truth = ThesisPlant(PARAMS)
            truth.packed[slots] *= factor
            for controller in ("pid", "sliding_mode"):
                for reference in (SINE, STEP):
                    run = _run("thesis", controller, reference, duration_s=6.0, truth=truth)
                    assert run.trip is None, (name, factor, controller, reference.describe(), run.trip)
    truth = ThesisPlant(PARAMS)
    truth.packed[td.I_TAU_EXT] = 0.05
    assert _run("thesis", "pid", STEP, duration_s=10.0, truth=truth).trip is None


# -- a stalled actuator -----------------------------------------------------------------


@pytest.mark.parametrize("controller", ["pid", "sliding_mode"])
@pytest.mark.parametrize("fault_t_s", [1.0, 5.0])
def test_stall_on_the_sine(controller: str, fault_t_s: float) -> None:
    run = _run("twin", controller, SINE, duration_s=fault_t_s + 2.0, fault="stall", fault_t_s=fault_t_s)
    assert run.code == il.TRIP_ACTUATOR_STALL, run.trip
    assert run.t_trip - fault_t_s <= 0.2  # measured: 0.15 to 0.17 s


@pytest.mark.parametrize("controller", ["pid", "sliding_mode"])
@pytest.mark.parametrize("period_s", [2e-4, 2e-2])
def test_stall_at_other_rates(controller: str, period_s: float) -> None:
    run = _run("twin", controller, SINE, duration_s=7.0, fault="stall", fault_t_s=5.0, period_s=period_s)
    assert run.code == il.TRIP_ACTUATOR_STALL, run.trip
    assert run.t_trip - 5.0 <= 0.25


@pytest.mark.parametrize(
    ("controller", "expect"),
    [
        ("backstepping", il.TRIP_ACTUATOR_STALL),
        ("pid", il.TRIP_ACTUATOR_STALL),
        ("sliding_mode", il.TRIP_ACTUATOR_STALL),
    ],
)
def test_stall_on_a_held_reference_is_caught_once_the_step_asks(controller: str, expect: int | None) -> None:
    """Stalled at 0.5 s, before the step: the command asks nothing of the rod until the
    step; then each law asks for more than 5 % of full speed and trips within 0.2 s
    (backstepping, whose rod loop follows a force target, asks least: 0.18 s)."""
    run = _run("twin", controller, STEP, duration_s=5.0, fault="stall", fault_t_s=0.5)
    assert run.code == expect, run.trip
    if expect is not None:
        assert 1.0 < run.t_trip <= 1.2  # measured: 0.18, 0.07 and 0.10 s after the step
    else:
        assert np.ptp(run.truth) <= math.radians(0.5)


# -- spike, NaN, leak -------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["thesis", "twin"])
def test_spike(kind: str) -> None:
    """A 30° spike trips at its sample; at the first sample (nothing to compare with) at the
    second, when the reading jumps back."""
    run = _run(kind, "pid", SINE, duration_s=4.0, fault="spike", fault_t_s=3.0)
    assert run.code == il.TRIP_SPIKE and run.t_trip == pytest.approx(3.0)
    assert run.trip is not None and run.trip.value == pytest.approx(SPIKE_RAD, abs=1e-3)
    run = _run(kind, "pid", SINE, duration_s=1.0, fault="spike", fault_t_s=0.0)
    assert run.code == il.TRIP_SPIKE and run.t_trip == pytest.approx(1e-3)


@pytest.mark.parametrize("kind", ["thesis", "twin"])
def test_nan_readings_are_left_to_the_interlocks(kind: str) -> None:
    """Ten NaN angles (the interlocks trip on them) are no host-check trip, raise nothing,
    and leave the checks working: the rest of the run is clean."""
    run = _run(kind, "sliding_mode", SINE, duration_s=10.0, fault="nan", fault_t_s=3.0)
    assert run.trip is None, run.trip


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_leak(controller: str) -> None:
    """0.1 mL/s out of the biceps line: 0.02 mL is gone in 0.2 s."""
    run = _run("twin", controller, SINE, duration_s=6.0, fault="leak", fault_t_s=5.0)
    assert run.code == il.TRIP_LEAK, run.trip
    assert 0.19 <= run.t_trip - 5.0 <= 0.23


# -- lifecycle --------------------------------------------------------------------------


class _Signatures:
    """A numba function that records the argument types of each call."""

    def __init__(self, fn: Any, seen: list[tuple[str, tuple[Any, ...]]]) -> None:
        self.fn, self.seen = fn, seen

    def __call__(self, *args: Any) -> Any:
        types = tuple(numba.typeof(a) for a in args)  # type: ignore[no-untyped-call]
        self.seen.append((self.fn.__name__, types))
        return self.fn(*args)


@pytest.mark.parametrize("kind", ["thesis", "twin"])
def test_warm_up_calls_every_numba_path_before_the_first_sample(kind: str, monkeypatch: Any) -> None:
    """Every numba call the checks make in a run (a stuck sensor, then its trip) has the
    argument types of a call warm_up made: nothing compiles or loads after the first sample."""
    import hamlab.loop.host_checks as hc

    seen: list[tuple[str, tuple[Any, ...]]] = []
    speed = _Signatures(actuator.actuator_speed_command, seen)
    monkeypatch.setattr(hc, "actuator_speed_command", speed)
    warm: set[tuple[str, tuple[Any, ...]]] = set()

    def wrap(checks: HostChecks) -> None:
        if checks._model is not None:
            checks._model.rk4 = _Signatures(checks._model.rk4, seen)
        for name in ("_oil_fn", "_force_fn"):
            fn = getattr(checks, name)
            if fn is not None:
                setattr(checks, name, _Signatures(fn, seen))
        warm_up = checks.warm_up

        def recorded() -> None:
            warm_up()
            warm.update(seen)
            seen.clear()

        monkeypatch.setattr(checks, "warm_up", recorded)

    run = _run(kind, "pid", SINE, duration_s=6.0, fault="stuck", fault_t_s=5.0, on_checks=wrap)
    assert run.trip is not None
    names = {name for name, _ in warm}
    assert names == (
        {"rk4_step"}
        if kind == "thesis"
        else {"oil_volumes_at_zero_gauge_m3", "actuator_force_n", "actuator_speed_command"}
    )
    assert seen and set(seen) <= warm


def test_reset_starts_afresh() -> None:
    plant = ThesisPlant(PARAMS)
    checks = HostChecks(plant, DEFAULTS, 1e-3)
    r = np.array([0.0, math.nan, math.nan, math.nan, math.nan])
    assert checks.check(0.0, r, math.nan, np.zeros(3)) is None
    checks.reset()
    # without the reset this would be a spike from the reading before
    assert checks.check(0.0, r + 0.5, math.nan, np.full(3, 0.5)) is None
    assert math.isfinite(checks.model_angle_rad)
