"""The simulated rig's board: a watchdog that does not share the loop's fate.

The safety issue's defect 2: the watchdog was a thread of the loop's interpreter, so a
300 ms hang that held the GIL got the safe command after 304 ms, a 1 s SIGSTOP of the
loop's process let the twin reach 2.27 MPa, and after a ``disconnect`` the actuator kept
its last command. Here the plant runs on a board of its own (:mod:`hamlab.rig.sim_board`)
and each case is judged from the board's own record, the truth file, never from the host.

Real-time tests: nothing here sleeps to synchronise (waits poll with deadlines), the
margins are the watchdog's and one loop period, which the board keeps in plant time.
"""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from numba import njit

from hamlab import load_preset
from hamlab.errors import ConfigError, DeviceFault, LinkLost
from hamlab.loop.faults import HARDWARE, Fault, FaultInjector
from hamlab.plant import ThesisPlant
from hamlab.rig import sim_board as sb
from hamlab.rig.simulated import SimulatedRig

RIG = load_preset("thesis")
RATING_PA = RIG.safety.max_line_pressure_pa
LIMIT_RAD = RIG.safety.angle_max_rad
RATE_HZ = 1000.0
PERIOD_S = 1.0 / RATE_HZ
WATCHDOG = sb.STATE_NAMES.index("watchdog")
#: The boards' watchdog here: far shorter than the hang and the stop it must catch, far
#: longer than a loaded 2-core machine's own pauses of the tests' loops (20 ms, the
#: default at 1 kHz, was seen tripped by one).
WATCHDOG_S = 0.1
ACTIVE = sb.STATE_NAMES.index("active")

pytestmark = pytest.mark.realtime


def _truth(path: Path) -> pd.DataFrame:
    frame = pd.read_csv(path)
    assert list(frame.columns) == list(sb.TRUTH_COLUMNS)
    return frame


def _until(predicate, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.005)


def _drive(rig: SimulatedRig, seconds: float, volts: float = 2.0) -> None:
    """The loop's cadence: a read and a write each period (a slow sine of ``volts``)."""
    t_end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < t_end:
        rig.read()
        rig.write(volts * math.sin(2 * math.pi * 0.5 * k * PERIOD_S))
        k += 1
        time.sleep(PERIOD_S)


def _the_stop(frame: pd.DataFrame) -> pd.Series:
    """The first row of the board's own safe stop, after rows in which it was active."""
    state = frame["board_state"].to_numpy()
    assert (state == ACTIVE).any(), "the board never drove the host's commands"
    first_active = int(np.argmax(state == ACTIVE))
    tripped = np.flatnonzero(state[first_active:] == WATCHDOG)
    assert tripped.size, "the board's watchdog never acted"
    return frame.iloc[first_active + int(tripped[0])]


def _safe_after(frame: pd.DataFrame, t_trip: float, seconds: float = 3.0) -> None:
    """The true state inside the limits for ``seconds`` after the board's stop (which the
    record covers), and the board still in its stop all that time."""
    after = frame[(frame["time_s"] >= t_trip) & (frame["time_s"] <= t_trip + seconds)]
    assert frame["time_s"].iloc[-1] >= t_trip + seconds - 0.01, "the record ends too early"
    assert (after["board_state"] != ACTIVE).all()
    assert after["theta_rad"].abs().max() < LIMIT_RAD
    assert max(after["biceps_pressure_pa"].max(), after["triceps_pressure_pa"].max()) <= RATING_PA


@njit(nogil=False, cache=False)
def _spin(n: int) -> float:
    """A busy loop that holds the GIL (numba releases it only when asked: nogil=True)."""
    x = 0.5
    for _ in range(n):
        x = x * 1.0000001 + 1e-9
        if x > 2.0:
            x -= 1.0
    return x


def test_a_gil_holding_hang_of_the_host_gets_the_boards_safe_stop_within_the_watchdog(tmp_path: Path) -> None:
    rig = SimulatedRig(RIG, rate_hz=RATE_HZ, watchdog_s=WATCHDOG_S, linger_s=3.0)
    rig.record_truth(tmp_path)
    _spin(1000)  # compiled before it is timed
    fastest = math.inf  # the machine's own speed: a pause while timing only lengthens the hang
    for _ in range(3):
        t = time.perf_counter()
        _spin(2_000_000)
        fastest = min(fastest, time.perf_counter() - t)
    n_hang = int(2_000_000 * 0.35 / max(fastest, 1e-6))  # at least 350 ms
    ticks: list[float] = []
    stop = threading.Event()

    def heartbeat() -> None:  # a thread of the host (what the old watchdog was)
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.001)

    with rig:
        _drive(rig, 0.5)
        beat = threading.Thread(target=heartbeat, daemon=True)
        beat.start()
        t_hang = time.monotonic()
        _spin(n_hang)
        t_back = time.monotonic()
        stop.set()
        beat.join()
        with pytest.raises(DeviceFault, match="watchdog"):
            rig.read()  # the host learns what the board did
        assert rig.board_state == "watchdog"
    frame = _truth(rig.wait_truth(30.0))
    # The hang held the GIL: no thread of the host ran for most of it.
    gaps = np.diff([x for x in ticks if t_hang - 0.01 <= x <= t_back + 0.01])
    assert t_back - t_hang > 0.2 and gaps.max() > 0.8 * (t_back - t_hang)
    # The board's stop: at most the watchdog plus one period after the last command, and
    # during the hang (the host could do nothing).
    trip = _the_stop(frame)
    assert rig.watchdog_s < trip["command_age_s"] <= rig.watchdog_s + PERIOD_S
    assert trip["command_age_s"] <= rig.guarantees().hardware_watchdog_s  # what a run's start says
    assert t_hang <= trip["time_s"] <= t_back
    _safe_after(frame, trip["time_s"])


_CHILD = """
import sys, time
from hamlab import load_preset
from hamlab.rig.simulated import SimulatedRig
rig = SimulatedRig(load_preset("thesis"), rate_hz=1000.0, watchdog_s=float(sys.argv[2]))
rig.record_truth(sys.argv[1])
with rig:
    k = 0
    while True:
        rig.read()
        rig.write(6.0)  # held for a second, 6 V takes the biceps line to 2.35 MPa
        k += 1
        if k == 250:
            print(rig.board_state, time.monotonic(), flush=True)
        time.sleep(0.001)
"""


def test_sigstop_of_the_hosts_process_the_board_stops_safely_and_outlives_it(tmp_path: Path) -> None:
    watchdog_s = WATCHDOG_S
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(tmp_path), str(watchdog_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stderr is not None
        ready, _, _ = select.select([proc.stdout], [], [], 120.0)
        line = proc.stdout.readline() if ready else ""  # the child is in its loop
        assert line.startswith("active"), (line, proc.poll())
        os.kill(proc.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        time.sleep(1.0)  # the length of the stop, not a synchronisation
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)  # stopped, then gone: the board is on its own
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()
    truth = tmp_path / sb.TRUTH_FILE

    def lingered() -> bool:  # the board writes on for linger_s after its host died
        try:
            frame = pd.read_csv(truth)
        except (pd.errors.ParserError, pd.errors.EmptyDataError):
            return False
        return bool(len(frame) and frame["time_s"].iloc[-1] >= t_kill + 3.0 - 0.01)

    _until(lingered, 30.0, "the board's linger after its host died")
    frame = _truth(truth)
    trip = _the_stop(frame)
    assert watchdog_s < trip["command_age_s"] <= watchdog_s + PERIOD_S
    assert t_stop - watchdog_s <= trip["time_s"] <= t_stop + watchdog_s + PERIOD_S + 0.05
    _safe_after(frame, trip["time_s"])
    gone = frame[frame["time_s"] > t_kill + 0.1]
    assert (gone["board_state"] == sb.STATE_NAMES.index("host-gone")).all()


def test_the_disconnect_fault_ends_with_the_board_safe(tmp_path: Path) -> None:
    rig = SimulatedRig(RIG, rate_hz=RATE_HZ, faults=(Fault("disconnect", 0.3),), watchdog_s=WATCHDOG_S)
    rig.record_truth(tmp_path)
    with rig:
        rig.mark_start()
        deadline = time.monotonic() + 10.0
        with pytest.raises(LinkLost, match="disconnect"):
            while time.monotonic() < deadline:
                rig.read()
                rig.write(2.0)
                time.sleep(PERIOD_S)
        with pytest.raises(LinkLost):
            rig.write(2.0)
        rig.safe()  # never raises: it says why it could not reach the board
        assert "LinkLost" in rig.safe_error
        _until(lambda: rig.board_state == "watchdog", 5.0, "the board's own stop")
    frame = _truth(rig.wait_truth(30.0))
    trip = _the_stop(frame)
    assert rig.watchdog_s < trip["command_age_s"] <= rig.watchdog_s + PERIOD_S
    _safe_after(frame, trip["time_s"])
    # The actuator does not keep the last command: after the controlled phase, 0 V.
    late = frame[frame["time_s"] > trip["time_s"] + 1.0]
    assert (late["applied_command"] == 0.0).all()


def test_an_actuator_stall_on_the_thesis_plant_is_refused_up_front() -> None:
    with pytest.raises(ConfigError, match="thesis model has no actuator"):
        SimulatedRig(RIG, plant="thesis", faults=(Fault("actuator-stall", 1.0),))
    with pytest.raises(ConfigError, match="no actuator"):
        FaultInjector([Fault("actuator-stall", 0.0)], ThesisPlant(RIG))
    with pytest.raises(ConfigError, match="no oil lines"):
        SimulatedRig(RIG, plant="thesis", faults=(Fault("overpressure", 1.0),))


def test_the_truth_file_covers_the_linger_after_close(tmp_path: Path) -> None:
    linger_s = 1.5
    rig = SimulatedRig(RIG, rate_hz=RATE_HZ, watchdog_s=WATCHDOG_S, linger_s=linger_s)
    rig.configure()
    rig.record_truth(tmp_path / "run")  # after configure too: the board opens it then
    rig.activate()
    _drive(rig, 0.3)
    t_close = time.monotonic()
    rig.close()
    assert time.monotonic() - t_close < 0.1  # close() does not wait for the linger
    frame = _truth(rig.wait_truth(30.0))
    t = frame["time_s"].to_numpy()
    assert np.all(np.diff(t) > 0) and np.median(np.diff(t)) >= 1.0 / sb.TRUTH_MAX_HZ - 1e-9
    assert t[-1] >= t_close + linger_s - 0.01
    closed = frame[frame["time_s"] > t_close + 0.05]
    assert (closed["board_state"] == sb.STATE_NAMES.index("closed")).all()
    assert frame["biceps_pressure_pa"].notna().all() and frame["rod_velocity_m_per_s"].notna().all()
    assert (frame["board_state"] == ACTIVE).any()


def _commanded(rig: SimulatedRig) -> bool:
    """Write once; whether the board now drives the host's commands."""
    rig.write(1.0)
    return rig.board_state == "active"


def test_the_watchdog_latches_until_a_new_session_and_safe_is_the_boards_stop() -> None:
    rig = SimulatedRig(RIG, rate_hz=RATE_HZ, watchdog_s=2 * WATCHDOG_S)
    with rig:
        _until(lambda: _commanded(rig), 2.0, "the first commands")
        rig.safe()  # the host's safe: the board's stop, and its watchdog disarmed
        _until(lambda: rig.board_state == "safe", 2.0, "the host's safe stop")
        time.sleep(2 * rig.watchdog_s)  # no command for longer than the watchdog: still only safe
        assert rig.board_state == "safe"
        _until(lambda: _commanded(rig), 2.0, "a write after safe()")  # the host drives again
        _until(lambda: rig.board_state == "watchdog", 2.0, "the watchdog")
        for call in (rig.read, lambda: rig.write(1.0)):
            with pytest.raises(DeviceFault, match="watchdog"):
                call()
        assert rig.board_state == "watchdog"  # a write does not clear it
        rig.deactivate()
        rig.activate()  # a new session re-arms the board
        rig.read()
        _until(lambda: _commanded(rig), 2.0, "the new session")
    assert rig.last_command == rig.safe_command() == 0.0


def test_a_spike_is_one_reading_of_the_host_and_the_thesis_board_holds_its_arm() -> None:
    rig = SimulatedRig(
        RIG, plant="thesis", rate_hz=RATE_HZ, faults=(Fault("sensor-spike", 0.2),), watchdog_s=WATCHDOG_S
    )
    hold = rig.plant.hold_input(rig.plant.initial_state(0.0))
    with rig:
        rig.mark_start()
        angles = []
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            angles.append(rig.read().values[0])
            rig.write(hold)
            time.sleep(PERIOD_S)
        assert np.count_nonzero(np.abs(angles) > math.radians(20.0)) == 1
    # The thesis board's stop holds the arm: the U that balances it at its last angle.
    assert rig.safe_command() == pytest.approx(hold, rel=1e-3)
    assert rig.max_abs_angle_rad < math.radians(1.0)


def test_a_late_board_applies_every_command_at_its_post_time_and_does_not_trip(tmp_path: Path) -> None:
    """The OS may delay the board (here: SIGSTOP for 3 watchdogs). It catches up with
    every command the host wrote meanwhile, each from its post time, so neither the plant
    nor the watchdog sees a host that stalled."""
    rig = SimulatedRig(RIG, rate_hz=RATE_HZ)  # the default watchdog: 20 ms at 1 kHz
    rig.record_truth(tmp_path)
    posted: list[tuple[float, float]] = []
    with rig:
        assert rig._board is not None
        pid = rig._board.pid
        _until(lambda: _commanded(rig), 2.0, "the first commands")
        t_end = time.monotonic() + 0.3
        k = 0
        while time.monotonic() < t_end:
            k += 1
            if k == 100:
                os.kill(pid, signal.SIGSTOP)
                t_stop = time.monotonic()
            if k > 100 and time.monotonic() - t_stop > 3 * rig.watchdog_s and t_stop == t_stop:
                os.kill(pid, signal.SIGCONT)
                t_stop = math.nan
            rig.write(1e-3 * k)
            posted.append((time.monotonic(), 1e-3 * k))
            time.sleep(PERIOD_S)
        if t_stop == t_stop:
            os.kill(pid, signal.SIGCONT)
        _until(lambda: rig.board_stats["board_late_steps"] > 0, 2.0, "the board's catch-up")
        assert rig.board_state == "active"
    frame = _truth(rig.wait_truth(30.0))
    t_post = np.array([t for t, _ in posted])
    value = np.array([v for _, v in posted])
    rows = frame[(frame["time_s"] > t_post[0]) & (frame["time_s"] < t_post[-1])]
    rows = rows[np.min(np.abs(rows["time_s"].to_numpy()[:, None] - t_post[None, :]), axis=1) > 50e-6]
    expected = value[np.searchsorted(t_post, rows["time_s"].to_numpy()) - 1]
    applied = rows["applied_command"].to_numpy()
    assert len(rows) > 400 and np.allclose(applied, expected, rtol=0.0, atol=1e-9), rows[applied != expected]
    assert (rows["board_state"] == ACTIVE).all()


def test_the_hosts_read_write_and_safe_load_no_numba_code() -> None:
    """Nothing compiles or loads lazily on the host's side once the rig is configured: a
    first call of a numba function in a read (the faults' reset at the run's start) once
    stalled a SCHED_FIFO loop's first sample past its watchdog."""
    from numba.core import event

    rig = SimulatedRig(
        RIG, plant="thesis", rate_hz=RATE_HZ, faults=(Fault("sensor-spike", 0.05),), watchdog_s=0.5
    )
    with rig:
        with event.install_recorder("numba:compile") as recorder:
            rig.mark_start()
            _drive(rig, 0.1)
            rig.safe()
            rig.read()
            rig.safe_command()
            rig.guarantees()
        assert not recorder.buffer, [name for name, _ in recorder.buffer]


def test_each_board_uses_the_faults_physics_declared_for_its_plant() -> None:
    assert set(sb.KERNELS) == set(HARDWARE) == set(sb.KERNEL_FAULTS)
    for name, (oil, command) in sb.KERNEL_FAULTS.items():
        assert (HARDWARE[name].oil, HARDWARE[name].command) == (oil, command)
