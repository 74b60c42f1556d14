"""The safe stop of each plant (hamlab.plant.safe_stop), in virtual time.

The defects it answers (the safety issue): on the thesis plant "hold the last U" let the
arm fall to its end stop after a PID's trip; on the twin, 0 V while the arm moves fast
squeezed the biceps line above its 2.0 MPa rating. Each plant's stop is checked here
against the true state of the simulated plant for 3 s after the trip.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from hamlab import load_preset
from hamlab.control import make_controller
from hamlab.control.estimators import estimator_for
from hamlab.loop import interlocks as il
from hamlab.loop.clock import VirtualClock
from hamlab.loop.runner import run_loop
from hamlab.plant import ThesisPlant, TwinPlant
from hamlab.plant import safe_stop as ss
from hamlab.sim import LimitWarning, Sine, simulate
from hamlab.sim.sim_io import SimulatedIO

RIG = load_preset("thesis")
RATING_PA = RIG.safety.max_line_pressure_pa
LIMIT_RAD = RIG.safety.angle_max_rad
T = 1e-3


class _Truth:
    """Logs the plant's true state at every sample (what the sensors cannot hide)."""

    def __init__(self, io: SimulatedIO) -> None:
        self.io = io
        self.rows: list[tuple[float, ...]] = []

    def log(self, k, t_s, reading, measurement, reference, command, written, tripped) -> None:  # type: ignore[no-untyped-def]
        x = self.io.x
        pb, pt = (float(x[4]), float(x[5])) if x.size >= 6 else (math.nan, math.nan)
        self.rows.append((t_s, float(x[0]), float(x[1]), pb, pt, written, float(tripped)))


def _run_with_trip(plant, controller: str, trip_at_s: float, after_s: float = 3.0):  # type: ignore[no-untyped-def]
    """The controller on the ±20° sine until an external trip at ``trip_at_s``, then the
    plant's safe stop for ``after_s``: the true state at every sample."""
    ctrl = make_controller(controller, RIG, plant.kind)
    sine = Sine(0.1, math.radians(20.0))
    x0 = plant.initial_state(0.0)
    io = SimulatedIO(plant, x0, sensor=RIG.sensor)
    ctrl.reset()
    ctrl.bumpless_start(plant.hold_input(x0), *_start(x0, sine))
    est = estimator_for(RIG.sensor)
    est.at_interval(T)
    ilk = il.Interlocks.for_run(
        RIG.safety,
        input_limits=plant.input_limits,
        requires=ctrl.requires,
        plant_kind=plant.kind,
        params=RIG,
        sample_period_s=T,
        plant=plant,
    )
    n = round((trip_at_s + after_s) / T)
    clock = VirtualClock(T, n, io.advance)
    truth = _Truth(io)

    def on_sample(k: int, t: float) -> bool:
        if abs(t - trip_at_s) < 0.5 * T:
            ilk.trip_external(t, il.TRIP_ESTOP)
        return False

    run_loop(io, ctrl, est, sine, clock, ilk, truth, on_sample=on_sample)
    rows = np.asarray(truth.rows)
    return rows, rows[:, 0] > trip_at_s


def _start(x0, sine):  # type: ignore[no-untyped-def]
    from hamlab.control.signals import Measurement, ReferenceSample

    return Measurement(float(x0[0]), 0.0), ReferenceSample(*sine.at(0.0))


@pytest.mark.parametrize("controller", ["pid", "backstepping", "sliding_mode"])
@pytest.mark.parametrize("trip_at_s", [0.0, 1.3, 2.5, 6.2])
def test_the_thesis_plant_holds_its_last_trusted_angle(controller: str, trip_at_s: float) -> None:
    """Category 2 (hold): after the trip the arm stays inside ±45° for 3 s and settles at
    the angle it had when it was last measured (within 2°: the muscles' stiffness makes
    the held U's equilibrium stable), however fast it moved at the trip."""
    rows, after = _run_with_trip(ThesisPlant(RIG), controller, trip_at_s)
    th = rows[:, 1]
    assert np.all(np.abs(th[after]) < LIMIT_RAD)
    trusted = th[np.argmax(after) - 1]  # the true angle at the last sample before the trip
    hold = float(np.clip(trusted, -LIMIT_RAD + ss.STOP_MARGIN_RAD, LIMIT_RAD - ss.STOP_MARGIN_RAD))
    assert abs(th[-1] - hold) < math.radians(2.0)
    assert abs(rows[-1, 2]) < math.radians(1.0)  # at rest
    # The held U is constant from the trip on.
    written = rows[after, 5]
    assert np.ptp(written) == 0.0


def test_the_thesis_plant_refuses_to_hold_a_last_command_that_drives_it_to_the_stop() -> None:
    """The defect: "hold-last" after a PID's trip let the arm fall to 44° (the preset
    may still choose it, knowingly); the plant's own stop holds it."""
    rig = RIG.replace(safety=RIG.safety.model_copy(update={"safe_state": "hold-last"}))
    plant = ThesisPlant(rig)
    ctrl = make_controller("pid", rig, "thesis")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(plant, ctrl, Sine(0.1, math.radians(20.0)), duration_s=1.0)
    assert res.trip is None  # (the comparison below is the stop's, not a trip's)
    rows, after = _run_with_trip(ThesisPlant(RIG), "pid", 0.11)
    assert np.max(np.abs(rows[after, 1])) < math.radians(25.0)


@pytest.mark.parametrize(
    ("drive_v", "drive_s"), [(6.0, 0.1), (12.0, 0.1), (12.0, 0.3), (-12.0, 0.1), (-6.0, 0.3)]
)
def test_the_twins_stop_does_not_squeeze_a_line_past_its_rating(drive_v: float, drive_s: float) -> None:
    """Category 1 (pressure-aware): an arm set moving fast by a full command, then
    stopped. At 0 V (category 0) the arm's momentum squeezes its line above the rating
    in some of these cases; under the plant's stop the rod gives way (the damper) and
    relieves a line above 80 % of its rating (a proportional relief: a line may pass the
    relief pressure by a little), so every line stays under the rating."""
    plant = TwinPlant(RIG)
    lim = il.pack_limits(
        RIG.safety,
        input_limits=plant.input_limits,
        requires=(),
        plant_kind="twin",
        params=RIG,
        sample_period_s=T,
    )

    def after_stop(law: str) -> tuple[float, float]:
        io = SimulatedIO(plant, plant.initial_state(0.0), sensor=RIG.sensor)
        io.write(drive_v)
        for _ in range(round(drive_s / T)):
            io.advance(T)
        p_at_trip = max(io.x[4], io.x[5])
        ist = il.initial_state(lim)
        ist[ss.I_TRUST_TH] = io.x[0]
        peak = 0.0
        for _ in range(round(3.0 / T)):
            meas = io.read(0.0)
            u = 0.0 if law == "zero" else plant.parts.safe_stop(plant.packed, lim, ist, meas, drive_v, 1.0, T)
            io.write(u)
            io.advance(T)
            peak = max(peak, io.x[4], io.x[5])
        return p_at_trip, peak

    p_trip, peak = after_stop("plant")
    assert p_trip < RATING_PA
    assert peak <= max(p_trip, 0.9 * RATING_PA)
    _, peak_zero = after_stop("zero")
    assert peak <= peak_zero + 1.0  # never worse than removing power at once


def test_zero_at_speed_exceeds_the_rating_which_the_plant_stop_avoids() -> None:
    """The defect itself, kept as a fact: 12 V for 0.1 s (≈ 64°/s), then 0 V, squeezes the
    biceps line past 2.0 MPa."""
    plant = TwinPlant(RIG)
    io = SimulatedIO(plant, plant.initial_state(0.0), sensor=RIG.sensor)
    io.write(12.0)
    for _ in range(100):
        io.advance(T)
    assert math.degrees(io.x[1]) > 35.0
    io.write(0.0)
    peak = 0.0
    for _ in range(1000):
        io.advance(T)
        peak = max(peak, io.x[4])
    assert peak > RATING_PA


@pytest.mark.parametrize("kind", ["thesis", "twin"])
def test_the_compiled_loop_runs_the_same_safe_stop(kind: str) -> None:
    """A trip in the compiled fast path and in the plain loop: bit-for-bit the same."""
    rig = RIG.replace(safety=RIG.safety.model_copy(update={"angle_max_rad": math.radians(10.0)}))
    plant = ThesisPlant(rig) if kind == "thesis" else TwinPlant(rig)
    out = {}
    for loop in ("compiled", "python"):
        ctrl = make_controller("backstepping", rig, kind)
        with pytest.warns(LimitWarning, match="interlock tripped"):
            res = simulate(plant, ctrl, Sine(0.1, math.radians(20.0)), duration_s=6.0, loop=loop)  # type: ignore[arg-type]
        assert res.trip is not None and res.trip.code == il.TRIP_ANGLE_HIGH
        out[loop] = res.to_pandas()
    cols = [c for c in out["compiled"].columns if c == "theta_rad" or "applied" in c]
    assert len(cols) == 2
    for col in cols:
        np.testing.assert_array_equal(out["compiled"][col].to_numpy(), out["python"][col].to_numpy())
    th = out["compiled"]["theta_rad"].to_numpy()
    assert np.max(np.abs(th)) < math.radians(45.0)
