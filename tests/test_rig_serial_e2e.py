"""End to end through the emulator: the host killed mid-run (the board's watchdog stops
the actuator on its own), closed-loop tracking against the simulated rig at the same
rate, and the link's counters in a run's directory.

The emulator runs in this process (so its output can be watched sample by sample, in
device time); the host run that is killed is a subprocess. Real time is involved: the
bounds leave room for a loaded 2-core machine.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hamlab.control.registry import make_controller
from hamlab.experiments.protocols import load_protocol
from hamlab.params import RigParams
from hamlab.rig.emulator import Emulator, EmulatorSnapshot
from hamlab.rig.protocol import Fault, Status
from hamlab.rig.runner import RigRunResult, RigSession, RunnerSettings
from hamlab.rig.serial_rig import DEFAULT_RATE_HZ, SerialRig
from hamlab.rig.simulated import SimulatedRig

pytest.importorskip("serial", reason="the emulator tests open the pty with pyserial (hamlab[test])")

#: Wall-clock tests (``pytest -m "not realtime"`` leaves them out); no reruns: a safety test
#: that fails only sometimes is a defect to find, not to retry.
pytestmark = pytest.mark.realtime

WATCHDOG_MS = 50  # the board's (SerialRig's default); --watchdog 250 is the host runner's
PERIOD_S = 1 / DEFAULT_RATE_HZ
#: Slack for the emulator's own scheduling on a loaded machine (its samples jitter).
JITTER_S = 0.010


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from hamlab.cli import main; raise SystemExit(main())", *args]


def _wait_for(pred: object, timeout_s: float, what: str, proc: subprocess.Popen[bytes] | None = None) -> None:
    assert callable(pred)
    deadline = time.monotonic() + timeout_s
    while not pred():
        if proc is not None and proc.poll() is not None:
            err = proc.stderr.read().decode() if proc.stderr is not None else ""
            pytest.fail(f"the host run exited ({proc.returncode}) before {what}: {err[-2000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.005)


def test_kill_9_of_the_host_mid_run_zeroes_the_output_within_the_watchdog(
    rig: RigParams, tmp_path: Path
) -> None:
    with Emulator(rig, history=4000) as emu:  # 20 s of samples at 200 Hz
        host = subprocess.Popen(
            _cli(
                "rig",
                "run",
                "sine-0.1hz",
                "--backend",
                f"serial:{emu.port}",
                "--duration",
                "30",
                "--watchdog",
                "250",
                "--out",
                str(tmp_path / "run"),
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
        )
        try:
            _wait_for(lambda: emu.snapshot().output_q15 != 0, 30.0, "the actuator to move", host)
            time.sleep(1.5)
            assert host.poll() is None, "the host run ended before it was killed"
            snap = emu.snapshot()
            assert snap.status & Status.ARMED and not snap.faults, "the run tripped before the kill"
            host.send_signal(signal.SIGKILL)
            host.wait(timeout=5.0)
        finally:
            if host.poll() is None:
                host.kill()
                host.wait()
            if host.stderr is not None:
                host.stderr.close()
        assert host.returncode == -signal.SIGKILL
        _wait_for(lambda: emu.snapshot().faults, 2.0, "the board's watchdog to trip")
        time.sleep(0.5)  # it must stay at zero with nobody there
        hist = emu.history()

        zero = next(i for i, s in enumerate(hist) if s.faults)
        trip, before = hist[zero], hist[:zero]
        # The last command is the last change of the output before the trip: it arrived
        # within one sample before the first sample that applied it (the backstepping
        # command changes every sample of a sine).
        first_applied = max(
            i for i in range(1, len(before)) if before[i].output_q15 != before[i - 1].output_q15
        )
        t_cmd = before[first_applied].time_s
        delay_s = trip.time_s - t_cmd
        assert trip.faults == Fault.WATCHDOG and trip.output_q15 == 0 and trip.voltage_v == 0.0
        assert not trip.status & Status.ARMED
        assert WATCHDOG_MS / 1e3 - PERIOD_S - JITTER_S <= delay_s <= WATCHDOG_MS / 1e3 + PERIOD_S + JITTER_S
        assert all(s.output_q15 != 0 for s in before[first_applied:])  # held until the trip
        after: list[EmulatorSnapshot] = hist[zero:]
        assert after[-1].time_s - trip.time_s > 0.4
        assert all(s.output_q15 == 0 and s.voltage_v == 0.0 and s.faults == Fault.WATCHDOG for s in after)
        print(f"kill -9: last command -> output zero {delay_s * 1e3:.1f} ms of device time")

        # Only a new session's ARM moves it again (and clears the latched fault).
        with SerialRig(emu.port, rig, telemetry_timeout_s=0.25) as r:
            assert r.device_faults == ()
            for _ in range(10):
                r.write(3.0)
                r.read()
            assert r.last_telemetry is not None and r.last_telemetry.output == round(0.25 * 32767)


#: The default rate: in this test the emulator's device thread shares one Python process
#: (and its GIL) with the host loop, which at 500 Hz on a loaded 2-core machine missed
#: deadlines (21 of 100) and tripped; at 200 Hz it holds. 500 Hz and 1 kHz are exercised
#: in tests/test_rig_serial.py.
TRACK_RATE_HZ = DEFAULT_RATE_HZ
TRACK_DURATION_S = 6.0


def _track(rig_backend: SerialRig | SimulatedRig, out: Path | None) -> RigRunResult:
    proto = load_protocol("sine-0.1hz")
    _, reference = proto.runs()[0]
    ctrl = make_controller("pid", rig_backend.params, rig_backend.plant_kind)
    rig_backend.configure()
    try:
        return RigSession(
            rig_backend,
            ctrl,
            reference,
            duration_s=TRACK_DURATION_S,
            rate_hz=TRACK_RATE_HZ,
            out=out,
            transient_s=0.5 * TRACK_DURATION_S,
            # generous: the emulator's thread shares the GIL; a loaded CI machine must not trip
            settings=RunnerSettings(watchdog_s=0.5, max_missed_in_window=100),
        ).run()
    finally:
        rig_backend.close()


def test_tracking_through_the_emulator_is_within_twice_the_simulated_rigs(
    rig: RigParams, tmp_path: Path
) -> None:
    """sine-0.1hz with PID at the default 200 Hz: through the firmware core, the pty and the ADC's
    10-bit counts against the same twin simulated in-process. (The preset's backstepping
    cascade trips the biceps line's 2.0 MPa rating at t = 2.5 s through the emulator, at
    200 and 500 Hz: the pressure reading's ADC quantisation takes it over the limit the
    exact simulated pressure stays under, so PID is used here.)"""
    sim = _track(SimulatedRig(rig, plant="twin", rate_hz=TRACK_RATE_HZ, watchdog_s=0.5), None)
    with Emulator(rig) as emu:
        ser = _track(
            SerialRig(emu.port, rig, rate_hz=TRACK_RATE_HZ, telemetry_timeout_s=0.25), tmp_path / "run"
        )
    assert sim.trip is None and ser.trip is None, (sim.trip, ser.trip)
    s, e = sim.metrics, ser.metrics
    print(
        f"tracking at {TRACK_RATE_HZ} Hz: simulated rig max {s['max_error_deg']:.3f}° RMS "
        f"{s['rms_error_deg']:.3f}°, emulator max {e['max_error_deg']:.3f}° RMS {e['rms_error_deg']:.3f}°"
    )
    assert e["max_error_deg"] <= 2 * s["max_error_deg"]
    assert e["rms_error_deg"] <= 2 * s["rms_error_deg"]
    assert ser.timing["samples"] >= 0.9 * TRACK_RATE_HZ * TRACK_DURATION_S

    # The link's counters reach the run directory's timing.json.
    timing = json.loads((tmp_path / "run" / "timing.json").read_text())
    link = timing["link"]
    assert link == ser.timing["link"]
    assert link["telemetry_read"] >= 0.9 * TRACK_RATE_HZ * TRACK_DURATION_S
    for name in ("host_crc_errors", "host_framing_errors", "device_crc_errors", "device_framing_errors"):
        assert link[name] == 0, name
    assert {"host_frames_lost", "device_frames_lost", "device_overruns", "device_tx_dropped"} <= set(link)
