"""The fault matrix, in virtual time: every hardware fault × both plants × three controllers
× three fault times (t = 0, the sine's peak, its fastest crossing).

Each cell either is refused before the run (a fault the plant cannot have: the thesis
model has no actuator and no oil lines) or ends in a trip with the fault's reason, within
the fault's documented detection time, with the plant's safe stop written at the very
sample of the detection, and the plant's *true* state inside its limits for 3 s after the
trip (the joint inside ±45°, each line at most its 2.0 MPa rating), the safe stop's own
transient included.

Two limits of the thesis rig, asserted as what they are rather than hidden:

* a trip *on* the pressure rating happens once a line has reached it: the line is over
  its rating by at most 1 % and for at most :data:`OVER_RATING_S` (the stop
  relieves it). A trip margin below the rating would trip the shipped experiments: the
  twin runs the thesis's ±20° sine at 1.93-1.98 MPa (the twin's workspace issue);
* a sustained over-fill (``overpressure``: 0.2 mL/s forced into a closed line) can be
  relieved by the rod only while the rod has stroke left: the rating holds for
  :data:`OVERFILL_HOLD_S` after the trip (0.76-0.79 s measured), then only a relief valve,
  which the thesis rig does not have, could hold it.
 The simulator runs the same fault code as the simulated rig's board
(:mod:`hamlab.loop.faults`) and the same host checks as the rig runner
(:mod:`hamlab.loop.host_checks`); the rig's own copy of the matrix in real time is
``tests/test_rig.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hamlab import load_preset
from hamlab.control import make_controller
from hamlab.errors import ConfigError
from hamlab.loop import interlocks as il
from hamlab.loop.faults import Fault
from hamlab.plant import make_plant
from hamlab.sim import LimitWarning, Sine, simulate

RIG = load_preset("thesis")
SINE = Sine(0.1, math.radians(20.0))
RATING_PA = RIG.safety.max_line_pressure_pa
LIMIT_RAD = RIG.safety.angle_max_rad
AFTER_S = 3.0
T = 1e-3
OVER_RATING_S = 0.01
OVERFILL_HOLD_S = 0.75

#: Each fault: the trips it may end in, and its detection time (s after the fault), the
#: bound stated by the checks (hamlab.loop.host_checks) for these references.
FAULTS: dict[str, tuple[set[int], float]] = {
    "sensor-dropout": ({il.TRIP_NONFINITE_ANGLE}, 0.0),
    "sensor-spike": ({il.TRIP_SPIKE}, 0.001),  # at t = 0 there is nothing to compare: the next sample
    "stuck-sensor": ({il.TRIP_MODEL_RESIDUAL, il.TRIP_FROZEN_SENSOR, il.TRIP_TRACKING, il.TRIP_LEAK}, 2.5),
    "actuator-stall": ({il.TRIP_ACTUATOR_STALL}, 2.0),
    "leak": ({il.TRIP_LEAK}, 0.3),
    "overpressure": ({il.TRIP_LEAK, il.TRIP_PRESSURE_BICEPS}, 0.3),
}
CONTROLLERS = ("pid", "backstepping", "sliding_mode")
TIMES = (0.0, 2.5, 5.0)


@pytest.mark.parametrize("fault_at_s", TIMES)
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("plant_kind", ["thesis", "twin"])
@pytest.mark.parametrize("kind", list(FAULTS))
def test_every_fault_trips_in_time_and_the_true_state_stays_inside(
    kind: str, plant_kind: str, controller: str, fault_at_s: float
) -> None:
    reasons, detect_s = FAULTS[kind]
    plant = make_plant(plant_kind, RIG)
    ctrl = make_controller(controller, RIG, plant_kind)
    fault = Fault(kind, fault_at_s)
    duration = fault_at_s + detect_s + AFTER_S + 0.5
    if plant_kind == "thesis" and kind in ("actuator-stall", "leak", "overpressure"):
        with pytest.raises(ConfigError, match=f"fault {kind}"):
            simulate(plant, ctrl, SINE, duration_s=duration, faults=[fault])
        return
    with pytest.warns(LimitWarning):
        res = simulate(plant, ctrl, SINE, duration_s=duration, faults=[fault])
    trip = res.trip
    assert trip is not None, f"{kind}@{fault_at_s} on {plant_kind} under {controller}: no trip"
    assert trip.code in reasons, trip.message()
    assert fault_at_s - 1e-9 <= trip.t_s <= fault_at_s + detect_s + 1e-9, trip.message()
    k = int(np.argmax(res.tripped))
    assert res.time_s[k] == pytest.approx(trip.t_s)  # the safe stop's command at that very sample
    hold_s = OVERFILL_HOLD_S if kind == "overpressure" else AFTER_S
    after = (res.time_s >= trip.t_s - 1e-9) & (res.time_s <= trip.t_s + hold_s)
    assert res.time_s[after][-1] >= trip.t_s + hold_s - 1.5 * T
    assert np.max(np.abs(res.theta_rad[after])) < LIMIT_RAD
    if plant_kind == "twin":
        for line in ("biceps_pressure_pa", "triceps_pressure_pa"):
            p = res.extra[line][after]
            over = p > RATING_PA
            assert np.count_nonzero(over) * T <= OVER_RATING_S, (line, trip.message())
            assert np.max(p) <= 1.01 * RATING_PA, (line, trip.message())


def test_host_faults_and_faults_after_the_end_are_refused() -> None:
    plant = make_plant("twin", RIG)
    ctrl = make_controller("pid", RIG, "twin")
    for text, match in (
        ("loop-stall@1", "host's fault"),
        ("disconnect@1", "host's fault"),
        ("leak@9", "run's end"),
    ):
        with pytest.raises(ConfigError, match=match):
            simulate(plant, ctrl, SINE, duration_s=2.0, faults=[text])


@pytest.mark.filterwarnings("ignore:twin. actuator rod at an end of its stroke:hamlab.sim.LimitWarning")
def test_a_clean_run_with_host_checks_does_not_trip() -> None:
    for kind in ("thesis", "twin"):
        for law in CONTROLLERS:
            res = simulate(
                make_plant(kind, RIG),
                make_controller(law, RIG, kind),
                SINE,
                duration_s=20.0,
                host_checks=True,
            )
            assert res.trip is None, (kind, law, res.trip and res.trip.message())
            assert res.info["loop"] == "python"
