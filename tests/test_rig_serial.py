"""The microcontroller backend behind the Rig interface, against the emulator over a pty:
SI readings, commands that move the rod, the safe state on every exit path, the board's
own trips (watchdog, e-stop, angle limit) surfacing as DeviceFault (a SafetyTrip), a lost
board as LinkLost, and what the board promises when the host dies.

Real time is involved: bounds on the board's timing are checked in device time (the
telemetry's time_us), host-side bounds are loose, so a loaded machine does not fail them.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator

import pytest

from hamlab import load_preset
from hamlab.control.signals import M_OMEGA, M_PB, M_PT, M_ROD, M_THETA
from hamlab.errors import ConfigError, DeviceFault, HardwareError, LinkLost, SafetyTrip
from hamlab.params import RigParams
from hamlab.rig import protocol as P  # noqa: N812 (the protocol namespace, short)
from hamlab.rig import serial_link
from hamlab.rig.counts import SensorScaling
from hamlab.rig.emulator import Emulator
from hamlab.rig.protocol import Fault, Status, Telemetry
from hamlab.rig.serial_rig import DEFAULT_RATE_HZ, SerialRig

pytest.importorskip("serial", reason="the emulator tests open the pty with pyserial (hamlab[test])")

#: Wall-clock tests (``pytest -m "not realtime"`` leaves them out); no reruns: a safety test
#: that fails only sometimes is a defect to find, not to retry.
pytestmark = pytest.mark.realtime

PERIOD_S = 1 / DEFAULT_RATE_HZ


@pytest.fixture
def emulator(rig: RigParams) -> Iterator[Emulator]:
    with Emulator(rig) as emu:
        yield emu


def _serial_rig(emulator: Emulator, params: RigParams) -> SerialRig:
    """A rig on the emulator whose read() waits up to 250 ms for a frame: the in-process
    emulator shares a loaded machine with the test, and the default (three periods, 15 ms)
    is tested on its own below."""
    return SerialRig(emulator.port, params, telemetry_timeout_s=0.25)


def _drive(r: SerialRig, volts: float, duration_s: float) -> list[Telemetry]:
    """Write ``volts`` and read, once per telemetry frame, for ``duration_s``."""
    frames: list[Telemetry] = []
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        r.write(volts)
        r.read()
        assert r.last_telemetry is not None
        frames.append(r.last_telemetry)
    return frames


def test_the_backend_declares_the_twin_in_volts(rig: RigParams) -> None:
    r = SerialRig("/dev/null", rig)  # nothing is opened before configure()
    assert (r.kind, r.plant_kind, r.input_unit) == ("serial", "twin", "V")
    assert r.input_limits == (-12.0, 12.0) and r.rate_hz == 200.0
    assert r.measured == ("theta_rad", "rod_position_m", "biceps_pressure_pa", "triceps_pressure_pa")
    assert r.safe_command() == 0.0 and r.state == "unconfigured"


@pytest.mark.parametrize(
    ("rate", "watchdog_ms", "expected_s"), [(200, 50, 0.055), (1000, 50, 0.051), (500, 20, 0.022)]
)
def test_the_boards_watchdog_is_what_stops_a_dead_host(
    rig: RigParams, rate: int, watchdog_ms: int, expected_s: float
) -> None:
    g = SerialRig("/dev/null", rig, rate_hz=rate, watchdog_ms=watchdog_ms).guarantees()
    # The firmware trips at the first sample more than watchdog_ms after the last command.
    assert g.hardware_watchdog_s == expected_s
    assert g.host_stall.startswith(
        f"the board's command watchdog (firmware) zeroes the output and disarms when no command has "
        f"arrived for {watchdog_ms} ms: at most {watchdog_ms} ms + one {1000 / rate:g} ms sample"
    )
    assert g.estop.startswith("wired to the board") and "DISARM" in g.safe_stop


def test_safety_limits_become_the_last_counts_inside_them(rig: RigParams) -> None:
    c = SerialRig("/dev/null", rig).config
    s = SensorScaling.from_params(rig)
    lo, hi = rig.safety.angle_min_rad, rig.safety.angle_max_rad
    assert (
        lo <= s.counts_to_angle_rad(c.angle_min_counts) and s.counts_to_angle_rad(c.angle_min_counts - 1) < lo
    )
    assert s.counts_to_angle_rad(c.angle_max_counts) <= hi < s.counts_to_angle_rad(c.angle_max_counts + 1)
    # The rod pot spans exactly the stroke: stroke ± 2 mm reaches both rails.
    assert (c.rod_min_counts, c.rod_max_counts) == (0, 1023)
    assert c.watchdog_ms == 50 and c.sample_rate_hz == 200 and c.telemetry_divider == 1


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"rate_hz": 300}, "rate_hz = 300 must be an integer dividing 1000"),
        (
            {"rate_hz": 500, "baudrate": 115200},
            r"rate_hz = 500 at 115200 baud: one 40-byte telemetry frame per sample is 20000 B/s, "
            r"174% of the line's 11520 B/s \(at most 80%\)",
        ),
        ({"baudrate": 0}, "baudrate = 0 must be a positive integer"),
        ({"watchdog_ms": 2}, "watchdog_ms = 2 must be in"),
    ],
)
def test_bad_settings_fail_before_the_port_is_opened(rig: RigParams, kw: dict[str, int], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SerialRig("/dev/null", rig, **kw)


@pytest.mark.parametrize(("rate", "baud"), [(1000, 1_000_000), (500, 1_000_000), (200, 115200)])
def test_rates_within_the_line_budget_are_accepted(rig: RigParams, rate: int, baud: int) -> None:
    r = SerialRig("/dev/null", rig, rate_hz=rate, baudrate=baud)
    assert r.config.sample_rate_hz == rate and r.config.telemetry_divider == 1
    assert r.baudrate == baud and r.telemetry_timeout_s == pytest.approx(3 / rate)


def test_the_default_baud_is_the_firmwares_1_mbaud() -> None:
    assert serial_link.DEFAULT_BAUD == P.LINK_BAUD == 1_000_000
    # One telemetry frame (the longest periodic frame) is 40 bytes on the wire.
    t = P.Telemetry(2**32 - 1, (1023,) * 4, P.Status(0xFF), P.Fault(0xFF), 0xFFFF, -1, *(0xFFFF,) * 6)
    assert len(P.encode(t, 0xFFFF)) == P.TELEMETRY_WIRE_BYTES == 40
    assert P.line_load(1000, 1_000_000) == pytest.approx(0.4)
    assert P.MAX_TELEMETRY_HZ == 1000 and P.line_telemetry_hz(115200) == 230


def test_a_1_khz_exchange_runs_through_the_emulator(emulator: Emulator, rig: RigParams) -> None:
    with SerialRig(emulator.port, rig, rate_hz=1000, telemetry_timeout_s=0.25) as r:
        frames = _drive(r, 3.0, 0.5)
        stats = r.link_stats
    # Device time: one frame a millisecond (the emulator's samples jitter on a loaded host).
    dt = [(b.time_us - a.time_us) % 2**32 for a, b in itertools.pairwise(frames)]
    span_ms = ((frames[-1].time_us - frames[0].time_us) % 2**32) / 1e3
    assert len(frames) >= 100 and sorted(dt)[len(dt) // 2] <= 1500
    assert stats["host_crc_errors"] == stats["device_crc_errors"] == stats["device_tx_dropped"] == 0
    assert stats["telemetry_read"] + stats["telemetry_skipped"] >= 0.5 * span_ms


def test_position_mode_actuator_is_refused() -> None:
    params = load_preset("thesis", twin={"actuator": {"input_mode": "position"}})
    with pytest.raises(ConfigError, match="input_mode = 'position'"):
        SerialRig("/dev/null", params)


def test_readings_are_plausible_si_values_at_mid(emulator: Emulator, rig: RigParams) -> None:
    with _serial_rig(emulator, rig) as r:
        assert r.state == "active"
        frames = _drive(r, 0.0, 0.1)
        t_s, v = r.read()
        assert abs(t_s - time.monotonic()) < 1.0
    assert len(frames) >= 5
    assert abs(v[M_THETA]) < 0.01  # mid position, within two ADC counts (4.3 mrad each)
    assert v[M_ROD] == pytest.approx(rig.twin.actuator.stroke_m / 2, abs=1e-3)
    assert math.isnan(v[M_OMEGA])  # no tachometer
    assert 0 < v[M_PT] < v[M_PB] < rig.safety.max_line_pressure_pa  # the preload holds the biceps line
    assert all(t.status & Status.ARMED and not t.faults for t in frames)
    d = r.describe()
    assert d["backend"] == "serial" and d["watchdog_ms"] == 50 and d["firmware_version"] == "0.1.0"
    stats = r.link_stats
    assert stats["host_crc_errors"] == stats["device_crc_errors"] == stats["device_frames_lost"] == 0
    assert stats["telemetry_read"] >= len(frames)


def test_positive_volts_extend_the_rod_and_negative_retract_it(emulator: Emulator, rig: RigParams) -> None:
    with _serial_rig(emulator, rig) as r:
        rod0 = r.read().values[M_ROD]
        out = _drive(r, 6.0, 0.3)
        rod_out = r.read().values[M_ROD]
        back = _drive(r, -6.0, 0.3)
        rod_back = r.read().values[M_ROD]
    assert out[-1].output == round(0.5 * 32767) and back[-1].output == -round(0.5 * 32767)
    # ~0.5 of the 76 mm/s no-load speed for 0.3 s: ~11 mm; ask for a third of it.
    assert rod_out > rod0 + 0.004
    assert rod_back < rod_out - 0.004


def _exit_normally(r: SerialRig) -> None:
    with r:
        _drive(r, 6.0, 0.1)


def _exit_by_exception(r: SerialRig) -> None:
    with pytest.raises(RuntimeError, match="controller failed"), r:
        _drive(r, 6.0, 0.1)
        raise RuntimeError("controller failed")


def _exit_by_interrupt(r: SerialRig) -> None:
    with pytest.raises(KeyboardInterrupt), r:
        _drive(r, 6.0, 0.1)
        raise KeyboardInterrupt


def _exit_by_closing_twice(r: SerialRig) -> None:
    r.configure()
    r.activate()
    _drive(r, 6.0, 0.1)
    r.close()
    r.close()


@pytest.mark.parametrize(
    "leave", [_exit_normally, _exit_by_exception, _exit_by_interrupt, _exit_by_closing_twice]
)
def test_every_exit_path_leaves_the_output_at_zero(emulator: Emulator, rig: RigParams, leave: object) -> None:
    r = _serial_rig(emulator, rig)
    assert callable(leave)
    leave(r)
    # The rig leaves only once a sample after its DISARM shows zero: no waiting here.
    snap = emulator.snapshot()
    assert snap.output_q15 == 0 and snap.voltage_v == 0.0
    assert r.state == "finalized" and r.shutdown_errors == [] and r.link is None
    assert r.last_telemetry is not None and not r.last_telemetry.status & Status.ARMED
    with pytest.raises(HardwareError, match="read\\(\\) in state 'finalized'"):
        r.read()


def test_a_silent_host_is_stopped_by_the_boards_watchdog(emulator: Emulator, rig: RigParams) -> None:
    with _serial_rig(emulator, rig) as r:
        _drive(r, 3.0, 0.1)
        r.write(3.0)  # the last command
        t_last = time.monotonic()
        frames: list[Telemetry] = []
        with pytest.raises(
            DeviceFault, match=r"WATCHDOG \(no command within the watchdog \(50 ms\)\)"
        ) as info:
            while time.monotonic() - t_last < 2.0:
                try:
                    r.read()
                finally:
                    assert r.last_telemetry is not None
                    frames.append(r.last_telemetry)
        t_trip = time.monotonic()
        assert emulator.snapshot().output_q15 == 0
        assert r.device_faults == ("WATCHDOG",)
        # The declared fault: the runner trips on its kind; `except SafetyTrip` still catches it.
        assert info.value.kind == "device" and isinstance(info.value, SafetyTrip)
    trip = frames[-1]
    assert trip.output == 0 and trip.faults == Fault.WATCHDOG
    # The first sample after the last command arrived is the last change of its sequence.
    seqs = [f.last_command_seq for f in frames]
    first_seen = frames[seqs.index(seqs[-1])]
    # Device time: output zero at the first sample more than 50 ms after the command
    # arrived (within one period before first_seen), allowing the emulator 5 ms of jitter.
    assert (
        50_000 - PERIOD_S * 1e6 - 5_000
        <= trip.time_us - first_seen.time_us
        <= 50_000 + PERIOD_S * 1e6 + 5_000
    )
    assert all(f.output != 0 for f in frames[:-1])
    assert t_trip - t_last < 0.5  # host-observed, through the pty, on a loaded machine


def test_the_estop_trips_the_board_and_blocks_arming(emulator: Emulator, rig: RigParams) -> None:
    with _serial_rig(emulator, rig) as r:
        _drive(r, 3.0, 0.05)
        emulator.estop = True
        with pytest.raises(DeviceFault, match="ESTOP"):
            _drive(r, 3.0, 0.5)
        assert r.device_faults == ("ESTOP",) and emulator.snapshot().output_q15 == 0
    # Re-arming is refused while the e-stop is open, and the failed entry still closes.
    blocked = _serial_rig(emulator, rig)
    with pytest.raises(HardwareError, match=r"NOT_READY.*ESTOP"), blocked:
        pass
    assert blocked.state == "finalized"
    emulator.estop = False
    time.sleep(3 * PERIOD_S)
    with _serial_rig(emulator, rig) as r:
        assert r.device_faults == ()  # arming cleared the latched fault
        assert _drive(r, 3.0, 0.05)[-1].output == round(0.25 * 32767)


def test_the_boards_angle_limit_comes_from_the_preset(emulator: Emulator) -> None:
    params = load_preset("thesis", safety={"angle_max_rad": 0.05})
    with _serial_rig(emulator, params) as r:
        with pytest.raises(DeviceFault, match="ANGLE_HIGH"):
            _drive(r, 12.0, 1.5)
        assert r.device_faults == ("ANGLE_HIGH",) and r.last_telemetry is not None
        theta = SensorScaling.from_params(params).counts_to_angle_rad(r.last_telemetry.adc[0])
        assert 0.05 < theta < 0.1 and emulator.snapshot().output_q15 == 0


def test_a_protocol_version_mismatch_is_one_clear_error(
    emulator: Emulator, rig: RigParams, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(serial_link, "PROTOCOL_VERSION", 2)  # a newer host than the firmware
    r = _serial_rig(emulator, rig)
    with pytest.raises(HardwareError) as info, r:
        pass
    msg = str(info.value)
    assert "protocol version mismatch: device speaks 1, host speaks 2" in msg and "\n" not in msg
    assert info.value.__cause__ is None and r.state == "finalized" and r.link is None


def test_a_stalled_board_is_a_hardware_error_naming_the_silence(emulator: Emulator, rig: RigParams) -> None:
    r = SerialRig(emulator.port, rig, reply_timeout_s=0.2)
    default = r.telemetry_timeout_s
    assert default == pytest.approx(3 * PERIOD_S)
    with r:
        r.telemetry_timeout_s = 0.25  # a loaded machine must not trip this part
        _drive(r, 0.0, 0.05)
        r.telemetry_timeout_s = default
        # Stall the device thread but keep the pty open (as a hung board would).
        emulator._stop.set()
        assert emulator._thread is not None
        emulator._thread.join(timeout=2.0)
        with pytest.raises(LinkLost, match="no telemetry for 15 ms"):
            for _ in range(50):
                r.write(0.0)
                r.read()
    assert r.state == "finalized"
    assert r.shutdown_errors and "no reply to ARM" in r.shutdown_errors[0]


def test_a_vanished_board_is_a_hardware_error_and_the_exit_does_not_raise(
    emulator: Emulator, rig: RigParams
) -> None:
    r = _serial_rig(emulator, rig)
    with r:
        _drive(r, 0.0, 0.05)
        emulator.stop()
        with pytest.raises(LinkLost, match="serial"):
            for _ in range(50):
                r.write(0.0)
                r.read()
    assert r.state == "finalized" and r.link is None and r.shutdown_errors


def _measure(trials: int = 20) -> None:  # pragma: no cover - a bench, run by hand
    """Print the board's watchdog trip and the command latency, over the emulator's pty:
    ``python tests/test_rig_serial.py [trials]``."""
    import statistics

    params = load_preset("thesis")
    trip_ms: list[float] = []
    host_ms: list[float] = []
    lat_ms: list[float] = []
    with Emulator(params) as emu:
        for _ in range(trials):
            with _serial_rig(emu, params) as r:
                for k in range(20):  # command -> the first frame that applied it
                    volts = 3.0 + k % 2
                    q15 = round(volts / 12.0 * 32767)
                    r.write(volts)
                    t0 = time.monotonic()
                    while r.read() and r.last_telemetry is not None and r.last_telemetry.output != q15:
                        pass
                    lat_ms.append((time.monotonic() - t0) * 1e3)
                r.write(3.0)
                t_last = time.monotonic()
                frames: list[Telemetry] = []
                try:
                    while True:
                        r.read()
                        assert r.last_telemetry is not None
                        frames.append(r.last_telemetry)
                except SafetyTrip:
                    host_ms.append((time.monotonic() - t_last) * 1e3)
                assert r.last_telemetry is not None
                seqs = [f.last_command_seq for f in frames]
                trip_ms.append((r.last_telemetry.time_us - frames[seqs.index(seqs[-1])].time_us) / 1e3)

    def show(name: str, xs: list[float]) -> None:
        print(f"{name:48s} median {statistics.median(xs):6.1f} ms   max {max(xs):6.1f} ms   (n={len(xs)})")

    show("watchdog: first sample after command -> zero", trip_ms)
    show("watchdog: host's last write -> SafetyTrip", host_ms)
    show("command: write -> telemetry showing it applied", lat_ms)


if __name__ == "__main__":  # pragma: no cover
    import sys

    _measure(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
