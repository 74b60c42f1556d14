"""The real-time runner on the simulated rig: faults trip safely, every exit path is safe,
runs are crash-safe, and a wall-clock run tracks like the same run in virtual time.

These tests run in real time (a few seconds each) on the simulated backend; their
margins allow for a loaded 2-core machine.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hamlab import load_preset
from hamlab.cli import main
from hamlab.control import make_controller
from hamlab.errors import ConfigError
from hamlab.loop import interlocks as il
from hamlab.plant import TwinPlant
from hamlab.rig import simulated
from hamlab.rig.runner import RigSession, RunnerSettings, preflight, zero_offset_rad
from hamlab.rig.simulated import FAULT_KINDS, Fault, SimulatedRig
from hamlab.sim import LimitWarning, Sine, simulate

RIG = load_preset("thesis")
SINE = Sine(0.1, math.radians(20.0))
RATING_PA = RIG.safety.max_line_pressure_pa

#: Each fault and the trip it must end in (the reason the run directory gives).
EXPECTED = {
    "sensor-dropout": {il.TRIP_NONFINITE_ANGLE},
    "stuck-sensor": {il.TRIP_FROZEN_SENSOR, il.TRIP_TRACKING},
    "sensor-spike": {il.TRIP_SPIKE},
    "actuator-stall": {il.TRIP_ACTUATOR_STALL},
    "leak": {il.TRIP_LEAK},
    "overpressure": {il.TRIP_LEAK, il.TRIP_PRESSURE_BICEPS},
    "loop-stall": {il.TRIP_WATCHDOG, il.TRIP_OVERRUN},
    "disconnect": {il.TRIP_LINK},
}


#: The tests' watchdog and deadline policy: generous, so that a loaded CI machine does not
#: trip them by accident (the tests of those two set their own): a 0.5 s watchdog, and no
#: overrun trip (more than 100 misses in a window of 100 cannot happen).
CALM = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
#: The simulated board's own watchdog, as generous (its own tests are in test_sim_board.py).
BOARD_CALM_S = 0.5

#: Wall-clock tests (``pytest -m "not realtime"`` leaves them out); no reruns: a safety test
#: that fails only sometimes is a defect to find, not to retry.
pytestmark = pytest.mark.realtime


def _session(rig: SimulatedRig, duration_s: float, out: Path | None = None, **kw: object) -> RigSession:
    kw.setdefault("settings", CALM)
    ctrl = make_controller("backstepping", RIG, "twin")
    return RigSession(rig, ctrl, SINE, duration_s=duration_s, out=out, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_fault_trips_to_the_safe_state_inside_the_limits(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fault_at = 1.5
    settings = CALM
    if kind == "loop-stall":
        # a 1 s stall against a 0.2 s watchdog: far beyond a loaded machine's own stalls
        monkeypatch.setattr(simulated, "STALL_S", 1.0)
        settings = RunnerSettings(watchdog_s=0.2, max_missed_in_window=100)
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, faults=(Fault(kind, fault_at),), rate_hz=500.0)
    with rig:
        res = _session(rig, 6.0, tmp_path / "run", settings=settings).run()
        if kind == "disconnect":  # the host cannot reach it: it says so (the device's watchdog acts)
            assert "could not be written" in res.trip.detail  # type: ignore[union-attr]
        else:
            assert rig.last_command == rig.safe_command() == 0.0  # the safe state, at once
    assert rig.state == "finalized"
    assert res.trip is not None, f"{kind} did not trip"
    assert res.trip.code in EXPECTED[kind], res.trip.message()
    assert res.trip.t_s >= fault_at - 0.01
    # The joint stayed inside ±45° and the lines at their rating (+ one sample's ramp).
    assert rig.max_abs_angle_rad < RIG.safety.angle_max_rad
    assert rig.max_pressure_pa <= RATING_PA * 1.01
    # The run directory is complete and says why it ended.
    d = tmp_path / "run"
    stop = json.loads((d / "stop.json").read_text())
    assert (
        stop["completed"] and stop["reason"] in ("trip", "e-stop") and stop["trip"]["code"] == res.trip.code
    )
    events = [json.loads(line) for line in (d / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "trip" and e["reason"] == res.trip.reason for e in events)
    frame = pd.read_csv(d / "signals.csv")
    assert len(frame) == res.rows_logged
    assert kind == "disconnect" or frame["input_applied_v"].iloc[-1] == 0.0


def test_detection_is_within_one_period_of_the_fault_becoming_detectable(tmp_path: Path) -> None:
    """A NaN reading or a spike is detectable at the first sample it appears in."""
    for kind in ("sensor-dropout", "sensor-spike"):
        rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, faults=(Fault(kind, 1.0),), rate_hz=500.0)
        with rig:
            res = _session(rig, 3.0).run()
        assert res.trip is not None and 1.0 - 0.01 <= res.trip.t_s <= 1.0 + 2 * 0.002 + 0.01
        frame = res.frame()
        written = frame["input_applied_v"].to_numpy()
        tripped = frame["tripped"].to_numpy() != 0
        # The safe stop's controlled phase follows the trip, then the run ends at 0 V.
        first = int(np.argmax(tripped))
        assert written[-1] == 0.0 and tripped[first:].all()
        stop_s = frame["time_s"].iloc[-2] - frame["time_s"].iloc[first]
        assert 0.5 - 0.01 <= stop_s <= 0.5 + 0.05


def test_the_safe_state_on_every_exit_path() -> None:
    # An exception inside the rig's context.
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with pytest.raises(RuntimeError), rig:
        rig.write(6.0)
        raise RuntimeError("boom")
    assert rig.last_command == 0.0 and rig.state == "finalized"
    # KeyboardInterrupt inside the context.
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with pytest.raises(KeyboardInterrupt), rig:
        rig.write(-6.0)
        raise KeyboardInterrupt
    assert rig.last_command == 0.0
    rig.close()  # twice: harmless
    # A controller that raises in mid-run: a trip with the exception as its detail, the
    # plant's safe stop, and the run ends at the safe command (the exception does not leave
    # the rig in whatever state its last command put it).
    ctrl = make_controller("pid", RIG, "twin")
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    calls = {"n": 0}
    original = ctrl.step_vector

    def flaky(*a: object) -> float:
        calls["n"] += 1
        if calls["n"] == 200:
            raise ZeroDivisionError("a bug in a user's law")
        return original(*a)  # type: ignore[arg-type]

    object.__setattr__(ctrl, "step_vector", flaky)
    with rig:
        res = RigSession(rig, ctrl, SINE, duration_s=2.0, settings=CALM).run()
        assert rig.last_command == 0.0
    assert res.trip is not None and res.trip.code == il.TRIP_CONTROLLER
    assert "ZeroDivisionError: a bug in a user's law" in res.trip.detail
    assert res.stopped_by == "trip"


def test_estop_from_another_thread_ends_the_run_safely() -> None:
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with rig:
        s = _session(rig, 10.0)

        def estop_once_running() -> None:  # the warm-up may take long on a loaded machine
            while s.clock.t0 != s.clock.t0:
                time.sleep(0.01)
            time.sleep(0.5)
            s.estop()

        threading.Thread(target=estop_once_running, daemon=True).start()
        res = s.run()
        assert rig.last_command == 0.0
    assert res.trip is not None and res.trip.code == il.TRIP_ESTOP
    assert res.stopped_by == "e-stop" and res.timing["samples"] < 0.5 * 10.0 * rig.rate_hz  # ended early


def test_a_loop_that_cannot_keep_its_rate_trips() -> None:
    class Slow(SimulatedRig):
        def _read(self):  # type: ignore[no-untyped-def]
            if self._t0 == self._t0 and time.monotonic() - self._t0 > 0.5:
                time.sleep(0.012)  # each read takes more than twice the 5 ms period
            return super()._read()

    # 200 Hz and 50 misses of the last 100: a loaded machine alone does not trip it.
    rig = Slow(RIG, rate_hz=200.0)
    with rig:
        res = _session(rig, 3.0, settings=RunnerSettings(watchdog_s=0.5, max_missed_in_window=50)).run()
    assert res.trip is not None and res.trip.code == il.TRIP_OVERRUN
    assert 0.5 < res.trip.t_s < 2.0 and res.timing["missed_deadlines"] > 50


def test_a_wall_clock_run_tracks_like_the_same_run_in_virtual_time() -> None:
    duration = 10.0
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, rate_hz=500.0)
    with rig:
        res = _session(rig, duration, transient_s=5.0).run()
        assert rig.last_command == rig.safe_command() == 0.0  # a normal end is safe too
    assert res.trip is None and res.stopped_by == "clock"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LimitWarning)
        at_500 = load_preset("thesis", controller={"backstepping": {"sample_period_s": 0.002}})
        virtual = simulate(TwinPlant(at_500), make_controller("backstepping", at_500, "twin"), SINE,
                           duration_s=duration, transient_s=5.0)  # fmt: skip
    assert res.metrics["max_error_deg"] < 1.5 * virtual.metrics.max_error_deg
    # the deadlines a loaded machine passes by a whole period are skipped (and counted as missed)
    assert res.timing["samples"] > 0.7 * duration * 500


def test_kill_9_loses_at_most_one_flush_interval(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-c", "import sys; from hamlab.cli import main; sys.exit(main())",
           "rig", "run", "sine-0.1hz", "--duration", "30", "--rate", "500", "--watchdog", "500", "--max-missed", "100", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            ev = out / "events.jsonl"
            if ev.exists() and '"start"' in ev.read_text():
                break
            time.sleep(0.05)
        time.sleep(1.5)
        killed_unix = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (out / "stop.json").exists()  # visibly a crashed run
    start = next(json.loads(x) for x in (out / "events.jsonl").read_text().splitlines() if '"start"' in x)
    frame = pd.read_csv(out / "signals.csv")
    assert json.loads((out / "config.json").read_text())["kind"] == "rig-run"
    assert len(frame) > 100 and frame["time_s"].is_monotonic_increasing
    lost_s = (killed_unix - start["unix_s"]) - frame["time_s"].iloc[-1]
    assert lost_s <= 0.1 + 0.1  # one 100 ms flush interval, plus the start's own latency


def test_sigterm_stops_the_run_with_a_stop_document_and_exit_3(tmp_path: Path) -> None:
    out = tmp_path / "term"
    cmd = [sys.executable, "-c", "import sys; from hamlab.cli import main; sys.exit(main())",
           "rig", "run", "sine-0.1hz", "--duration", "30", "--watchdog", "500", "--max-missed", "100", "--out", str(out), "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (
        (out / "events.jsonl").exists() and '"start"' in (out / "events.jsonl").read_text()
    ):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 3, stderr
    data = json.loads(stdout)
    assert data["trip"]["code"] == il.TRIP_SIGNAL and "SIGTERM" in data["trip"]["detail"]
    stop = json.loads((out / "stop.json").read_text())
    assert stop["completed"] and stop["reason"] == "signal"
    assert pd.read_csv(out / "signals.csv")["input_applied_v"].iloc[-1] == 0.0


def test_cli_rig_run_json_and_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "rig",
        "run",
        "sine-0.1hz",
        "--duration",
        "2",
        "--rate",
        "200",
        "--watchdog",
        "500",
        "--max-missed",
        "100",
        "--json",
    ]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    data = json.loads(capsys.readouterr().out)
    keys = {
        "max_error_deg",
        "rms_error_deg",
        "trip",
        "lateness_p99_ms",
        "missed_deadlines",
        "rows_logged",
        "out",
    }
    assert keys <= set(data) and data["trip"] is None and data["rows_logged"] > 360
    # rerun of a rig run: the same protocol simulated on the twin, side by side
    assert main(["rerun", str(tmp_path / "a"), "--json"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    assert cmp["completed"] and cmp["plant"] == "twin" and cmp["angle_difference_rms_deg"] < 0.5
    assert cmp["rig_max_error_deg"] < 1.5 * cmp["sim_max_error_deg"] + 0.2
    # compare: the rig run and a simulated run side by side
    assert main(["run", "sine-0.1hz", "--plant", "twin", "--out", str(tmp_path / "sim"), "--json"]) == 0
    sim_dir = json.loads(capsys.readouterr().out)["runs"][0]["directory"]
    assert (
        main(["compare", "--runs", f"{tmp_path / 'a'},{sim_dir}", "--out", str(tmp_path / "cmp"), "--json"])
        == 0
    )
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["kind"] for r in rows] == ["rig", "simulation"] and all(r["max_error_deg"] < 5 for r in rows)
    assert (tmp_path / "cmp" / "compare_runs.png").stat().st_size > 10_000
    assert main([*args, "--out", str(tmp_path / "b"), "--fault", "disconnect@0.5"]) == 3
    data = json.loads(capsys.readouterr().out)
    assert data["trip"]["reason"] == "the link to the rig was lost" and data["trip"]["t_s"] >= 0.5
    assert "latency_s" in data["trip"]
    assert main([*args, "--fault", "nonsense@1"]) == 1
    assert "unknown kind 'nonsense'" in capsys.readouterr().err
    assert main(["rig", "run", "sine-0.1hz", "--backend", "bogus"]) == 2


def test_preflight_and_zero_on_the_simulated_rig(capsys: pytest.CaptureFixture[str]) -> None:
    # 200 Hz: the rate check's own tests are in test_rig_preflight.py (1 kHz asks a sample
    # to cost at most 0.5 ms at p99, which a loaded test machine can miss)
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, rate_hz=200.0)
    with rig:
        checks = preflight(rig)
    assert all(ok for _, ok, _ in checks), checks
    assert {name for name, _, _ in checks} >= {
        "angle readings finite",
        "actuator answers a test pulse in the right direction",
    }
    stalled = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, faults=(Fault("actuator-stall", 0.0),))
    with stalled:
        stalled.mark_start()
        assert not dict((n, ok) for n, ok, _ in preflight(stalled))[
            "actuator answers a test pulse in the right direction"
        ]
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    rig.configure()
    assert abs(zero_offset_rad(rig)) < 1e-3
    rig.close()
    assert main(["rig", "check", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True


def test_bad_faults_and_rates_are_one_line() -> None:
    with pytest.raises(ConfigError, match="unknown kind"):
        Fault.parse("melt@1")
    with pytest.raises(ConfigError, match="seconds"):
        Fault.parse("leak@-1")
    with pytest.raises(ConfigError, match="no oil lines"):
        SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, plant="thesis", faults=(Fault("leak", 0.0),))
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with rig, pytest.raises(ConfigError, match="--rate"):
        RigSession(rig, make_controller("pid", RIG, "twin"), SINE, duration_s=1.0, rate_hz=1e6)


def test_a_serial_rig_file_runs_the_microcontroller_backend(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from hamlab.rig.emulator import Emulator
    from hamlab.rig.rigfile import SerialRigFile, load_rig_file

    assert isinstance(load_rig_file("thesis-uno"), SerialRigFile)
    with Emulator(RIG) as emu:
        rf = tmp_path / "uno.toml"
        rf.write_text(
            f'name = "emulated"\nbackend = "serial"\nrate_hz = 200\n[serial]\nport = "{emu.port}"\n'
        )
        out = tmp_path / "run"
        args = ["rig", "run", "sine-0.1hz", "--backend", "serial", "--rig-file", str(rf), "--controller", "pid",
                "--duration", "2", "--watchdog", "500", "--max-missed", "100", "--out", str(out), "--json"]  # fmt: skip
        assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["rate_hz"] == 200.0 and data["rows_logged"] > 300 and data["trip"] is None
    assert "link" in json.loads((out / "timing.json").read_text())
    assert main(["rig", "run", "sine-0.1hz", "--backend", "serial", "--rig-file", "thesis-usb6221"]) == 2
    assert 'backend = "serial"' in capsys.readouterr().err


def test_an_estop_before_the_first_sample_is_the_operators_stop() -> None:
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with rig:
        s = _session(rig, 5.0)
        s.estop()  # e.g. pressed while the parts were still warming up
        res = s.run()
        assert rig.last_command == 0.0
    assert res.trip is not None and res.trip.code == il.TRIP_ESTOP
    assert res.stopped_by == "e-stop" and res.timing["samples"] < 10


def test_a_failing_warm_up_leaves_the_rig_safe_and_the_process_as_it_was(tmp_path: Path) -> None:
    """An exception before the first sample (a law that fails to compile or load) is an
    exit path too: safe command, the error recorded, the GC and switch interval restored."""
    import gc

    ctrl = make_controller("pid", RIG, "twin")

    def broken() -> None:
        raise RuntimeError("the law failed to compile")

    object.__setattr__(ctrl, "warm_up", broken)
    switch, gc_on = sys.getswitchinterval(), gc.isenabled()
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S)
    with rig, pytest.raises(RuntimeError, match="compile"):
        RigSession(rig, ctrl, SINE, duration_s=1.0, settings=CALM, out=tmp_path / "run").run()
    assert rig.last_command == 0.0
    assert sys.getswitchinterval() == switch and gc.isenabled() == gc_on and not gc.get_freeze_count()
    events = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "error" and "compile" in e["message"] for e in events)


def test_real_time_priority_and_locked_memory_end_with_the_run() -> None:
    """``--realtime`` raises the loop thread to SCHED_FIFO for the run only: a process that
    goes on (the panel) must not keep it, or every thread and process it starts (a browser)
    inherits it and competes with the next run's loop at the same priority."""
    before = os.sched_getscheduler(0)
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, plant="thesis", rate_hz=500.0)
    ctrl = make_controller("backstepping", RIG, "thesis")
    settings = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100, realtime_priority=True)
    seen: list[int] = []
    original = ctrl.step_vector

    def spy(*a: object) -> float:
        if not seen:
            seen.append(os.sched_getscheduler(0))
        return original(*a)  # type: ignore[arg-type]

    object.__setattr__(ctrl, "step_vector", spy)
    with rig:
        res = RigSession(rig, ctrl, SINE, duration_s=0.2, settings=settings).run()
    assert seen, res.summary()  # the law ran
    if seen[0] != os.SCHED_FIFO:
        pytest.skip("the OS gave no real-time priority here (not root, no CAP_SYS_NICE)")
    assert os.sched_getscheduler(0) == before
    status = Path("/proc/self/status").read_text()
    locked_kb = next(int(x.split()[1]) for x in status.splitlines() if x.startswith("VmLck:"))
    assert locked_kb == 0


def test_mpc_runs_on_the_rig_at_its_own_period() -> None:
    """MPC is designed for 20 ms; on a 500 Hz rig loop it used to be forced to 2 ms, where its
    QP does not converge: NaN at the first sample, a trip. It now runs every 10th sample
    (the controller owns its period), the interlocks and checks at every sample."""
    rig = SimulatedRig(RIG, watchdog_s=BOARD_CALM_S, plant="thesis", rate_hz=500.0)
    ctrl = make_controller("mpc", RIG, "thesis")
    with rig:
        res = RigSession(rig, ctrl, SINE, duration_s=2.0, settings=CALM).run()
    assert res.trip is None, res.trip.message()  # type: ignore[union-attr]
    written = res.frame()["input_applied_n"].to_numpy()[:-1]
    steps = np.count_nonzero(np.diff(written))
    assert steps <= len(written) // 10 + 1  # a new command every 10th sample at most
    assert res.metrics["max_error_deg"] < 5.0
