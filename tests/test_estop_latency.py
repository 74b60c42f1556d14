"""The panel's e-stop has a path of its own to the loop (issue 21, item 1): a slot in the
shared-memory block that the loop itself looks at before every read and every write, so no
lock, pipe or thread of the loop's process can delay it. Functional tests, not timings (the
latency is measured by ``benchmarks/bench_panel_estop.py``): with the pipe's path made deaf,
or the session's trip lock held, the e-stop still trips the loop, every sample that starts
after the request writes the safe command, and the run's stop document records the e-stop.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from hamlab import load_preset
from hamlab.control.registry import make_controller
from hamlab.loop import interlocks as il
from hamlab.rig import isolated
from hamlab.rig.isolated import ProcessSession, SessionJob, ThreadSession
from hamlab.rig.runner import RunnerSettings
from hamlab.rig.simulated import SimulatedRig
from hamlab.sim import Sine

RIG = load_preset("thesis")
RATE_HZ = 200.0
# A loaded machine must not trip these runs on anything but the e-stop.
CALM = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
ESTOP_REASON = il.REASONS[il.TRIP_ESTOP][0]


def _rig() -> SimulatedRig:
    # the board's watchdog as lenient as the runner's; no linger (no truth file is read here)
    return SimulatedRig(RIG, plant="twin", rate_hz=RATE_HZ, watchdog_s=0.5, linger_s=0.0)


def _deaf_listener(conn: Any, session: Any, shared: Any, finished: threading.Event, send: Any) -> None:
    """The child's pipe thread, blocked for the whole run: no command on the pipe is read."""
    del conn, session, shared, send
    finished.wait()


def _rig_with_a_deaf_pipe() -> SimulatedRig:
    """The rig factory, run in the loop's process before it starts its pipe thread: that
    thread is then :func:`_deaf_listener` (the pipe's ``estop`` is never delivered)."""
    isolated._listen = _deaf_listener
    return _rig()


def _job(out: Path, factory: Callable[[], SimulatedRig]) -> SessionJob:
    return SessionJob(
        rig_factory=factory,
        controller="backstepping",
        controller_changes={},
        reference=Sine(0.25, math.radians(10.0)),
        duration_s=30.0,
        rate_hz=RATE_HZ,
        out=out,
        settings=CALM,
    )


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _check_the_record(run: Path, t0: float, t_requested: float) -> None:
    """Every sample that began after the e-stop was requested wrote the safe command, the
    run ended there, and its stop document says it was the e-stop."""
    rows = pd.read_csv(run / "signals.csv")
    assert not rows.empty
    started_after = rows[t0 + rows["time_s"] > t_requested]
    # The loop may already have tripped and ended before the request returned, so no row need
    # begin after it; the record still ends on a tripped row.
    assert rows["tripped"].iloc[-1] == 1.0
    assert (started_after["tripped"] == 1.0).all(), started_after[
        ["time_s", "input_command_v", "input_applied_v", "tripped"]
    ]
    tripped = rows[rows["tripped"] == 1.0]
    first = tripped.iloc[0]
    # Its command is the safe one: the law was not consulted (the loop saw the e-stop before
    # the sample's read: the plant's safe stop wrote), or, seen before the write, the rig's
    # safe command replaced the law's.
    assert math.isnan(first["input_command_v"]) or first["input_applied_v"] == 0.0, first
    lo, hi = _rig().input_limits
    assert lo <= first["input_applied_v"] <= hi
    assert len(tripped) <= 2  # the e-stop ends the run at once: that sample, and the safe row after it
    assert rows["input_applied_v"].iloc[-1] == 0.0  # the twin's safe command (0 V: the worm gear holds)
    stop = json.loads((run / "stop.json").read_text())
    assert stop["completed"] and stop["reason"] == "e-stop", stop
    assert stop["trip"]["code"] == il.TRIP_ESTOP and stop["trip"]["reason"] == ESTOP_REASON
    assert stop["trip"]["detail"] == "e-stop"


@pytest.mark.realtime
def test_the_estop_trips_the_loop_through_shared_memory_when_its_pipe_is_deaf(tmp_path: Path) -> None:
    run = tmp_path / "run"
    ps = ProcessSession()
    try:
        ps.start(_job(run, _rig_with_a_deaf_pipe), rate_hz=RATE_HZ, input_unit="V")
        _wait(lambda: len(ps.rows) >= 40 or not ps.alive, 120.0, "the run's first samples")
        assert ps.alive and not ps.tripped, ps.error
        ps.estop()
        t_requested = time.monotonic()  # after estop() returned: the request is in the block
        ev = ps.wait_tripped(20.0)
        assert ev is not None and ev.code == il.TRIP_ESTOP, ev
        assert ps.estop_slot.requests == 1 and math.isfinite(ps.estop_slot.acted_s)  # the loop saw it
        ps.join(60.0)
        assert not ps.alive
        t0 = ps.t0
    finally:
        ps.close()
    assert ps.error == "" and ps.result is not None, ps.error
    assert ps.result.stopped_by == "e-stop"
    _check_the_record(run, t0, t_requested)


@pytest.mark.realtime
def test_a_threads_estop_never_waits_on_the_sessions_trip_lock(tmp_path: Path) -> None:
    """The in-process handle keeps the same path: with the session's trip lock held (as a
    watchdog's or a pipe thread's trip holds it), ``estop()`` returns and the loop trips."""
    run = tmp_path / "run"
    handle = ThreadSession(_job(run, _rig), make_controller("backstepping", RIG, "twin"))
    lock = handle.session._trip_lock
    try:
        _wait(lambda: len(handle.rows) >= 40 or not handle.alive, 60.0, "the run's first samples")
        assert handle.alive and not handle.tripped, handle.error
        with lock:
            caller = threading.Thread(target=handle.estop, name="test-estop-caller", daemon=True)
            caller.start()
            caller.join(10.0)
            assert not caller.is_alive(), "estop() waited on the trip lock"
            t_requested = time.monotonic()
            ev = handle.wait_tripped(20.0)
            assert ev is not None and ev.code == il.TRIP_ESTOP, ev
            handle.join(60.0)  # the run ends with the lock still held
            assert not handle.alive
    finally:
        handle.stop()
        handle.join(60.0)
    assert handle.error == "" and handle.result is not None, handle.error
    assert handle.result.stopped_by == "e-stop"
    _check_the_record(run, handle.t0, t_requested)
