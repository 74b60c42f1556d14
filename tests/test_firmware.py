"""The microcontroller backend: C core unit tests, the AVR build's fit, the Python codec
against the C one, and the emulator over a real pty (watchdog, limits, versions)."""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hamlab.errors import ConfigError, HardwareError
from hamlab.rig import protocol as P  # noqa: N812 (the protocol namespace, short)
from hamlab.rig.emulator import Emulator
from hamlab.rig.native import NativeCore, c_crc16, c_roundtrip, firmware_dir
from hamlab.rig.serial_link import SerialLink

FIRMWARE = firmware_dir()
pytest.importorskip("serial", reason="the emulator tests open the pty with pyserial (hamlab[test])")


def _make(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "-C", str(FIRMWARE), *args], capture_output=True, text=True, check=False)


# -- the C core ------------------------------------------------------------------------


def test_c_unit_tests_pass() -> None:
    proc = _make("test")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"\d+ checks, 0 failures", proc.stdout)


def _sanitizers_missing(tmp: Path) -> str | None:
    """Why the C compiler cannot build and run a program with ASan and UBSan, or None."""
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        return f"no C compiler {cc!r} on PATH"
    src, exe = tmp / "s.c", tmp / "s"
    src.write_text("int main(void) { return 0; }\n")
    build = subprocess.run(
        [cc, "-fsanitize=address,undefined", "-o", str(exe), str(src)],
        capture_output=True,
        text=True,
        check=False,
    )
    if build.returncode != 0:
        return f"{cc} lacks -fsanitize=address,undefined: {build.stderr.strip().splitlines()[-1:]}"
    run = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
    if run.returncode != 0:  # e.g. ASan cannot reserve its shadow memory in this sandbox
        return f"a sanitized program does not run here: {run.stderr.strip()[:200]}"
    return None


def test_the_core_survives_200k_fuzzed_frames_under_asan_and_ubsan(tmp_path: Path) -> None:
    why = _sanitizers_missing(tmp_path)
    if why is not None:
        pytest.skip(why)
    proc = _make("-B", "fuzz", "FUZZ_SEED=20240611", "FUZZ_FRAMES=200000")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "fuzz: 200000 frames, seed 20240611, 0 failures" in out
    assert "ERROR: AddressSanitizer" not in out and "runtime error" not in out
    counted = {
        m[1]: (int(m[2]), int(m[3]))
        for m in re.finditer(r"^(\S.*?)\s+(\d+) sent,\s+(\d+) counted", out, re.M)
    }
    for kind in ("bad CRC", "wrong version", "wrong length", "too long"):
        sent, bad = counted[kind]
        assert sent > 10_000 and bad == sent, kind
    assert counted["valid"][1] == counted["unknown type"][1] == 0


def test_native_library_builds_warning_free() -> None:
    proc = _make("-B", "native")  # -Wall -Wextra -Werror -pedantic -Wconversion
    assert proc.returncode == 0, proc.stderr


@pytest.mark.skipif(
    shutil.which("avr-gcc") is None, reason="avr-gcc not installed (apt-get install gcc-avr avr-libc)"
)
def test_avr_build_fits_the_atmega328p() -> None:
    proc = _make("avr")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"flash (\d+) / (\d+) bytes.*RAM (\d+) / (\d+) bytes", proc.stdout)
    assert m, proc.stdout
    flash, flash_max, ram, ram_max = map(int, m.groups())
    assert (flash_max, ram_max) == (32768 - 512, 2048)
    assert 0 < flash <= flash_max and 0 < ram <= ram_max
    # The gate really gates: a build that does not fit fails.
    small = _make("avr", f"FLASH_MAX={flash - 1}")
    assert small.returncode != 0 and "exceeds" in small.stdout


# -- Python codec against the C codec --------------------------------------------------

MESSAGES: list[P.Message] = [
    P.Hello(),
    P.Config(
        sample_rate_hz=500, channel_mask=0x3, telemetry_divider=2, angle_min_counts=300, angle_max_counts=700
    ),
    P.Arm(arm=True),
    P.Arm(arm=False),
    P.Command(value=-32767),
    P.Command(value=12345),
    P.HelloReply(1, (0, 1, 0), P.Board.ATMEGA328P, 4, 1000),
    P.Telemetry(
        4_000_000_123,
        (1, 1023, 0, 512),
        P.Status.ARMED | P.Status.CONFIGURED,
        P.Fault(0),
        65535,
        -20000,
        1,
        2,
        3,
        4,
        5,
        6,
    ),
    P.FaultReport(77, P.Fault.WATCHDOG, P.Fault.WATCHDOG | P.Fault.ESTOP, 400, 500, 9),
    P.Ack(P.MsgType.CONFIG, 513),
    P.Nack(P.MsgType.ARM, 2, P.NackReason.NOT_READY, int(P.Fault.ESTOP)),
]


def test_crc_matches_the_c_core_and_the_check_value() -> None:
    rng = random.Random(1)
    assert P.crc16_ccitt_false(b"123456789") == c_crc16(b"123456789") == 0x29B1
    for n in (0, 1, 7, 64, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert P.crc16_ccitt_false(data) == c_crc16(data)


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips_through_the_c_structs(msg: P.Message) -> None:
    wire = P.encode(msg, seq=0x1234)
    assert c_roundtrip(wire) == wire
    (packet,) = P.StreamDecoder().feed(wire)
    assert (packet.seq, packet.message) == (0x1234, msg)


def test_cobs_round_trips_frames_with_many_zeros_and_long_runs() -> None:
    rng = random.Random(2)
    for n in (0, 1, 253, 254, 255, 600):
        data = bytes(rng.choice((0, 0, rng.randrange(1, 256))) for _ in range(n))
        enc = P.cobs_encode(data)
        assert 0 not in enc and P.cobs_decode(enc) == data
    assert P.cobs_decode(P.cobs_encode(bytes(range(1, 256)) * 2)) == bytes(range(1, 256)) * 2


def _armed_core() -> tuple[NativeCore, P.StreamDecoder, list[int]]:
    core, dec, seq = NativeCore(P.Board.NATIVE), P.StreamDecoder(), [0]

    def send(msg: P.Message) -> None:
        core.rx(P.encode(msg, seq[0]), 0)
        seq[0] += 1

    send(P.Hello())
    send(P.Config(sample_rate_hz=200, angle_min_counts=100, angle_max_counts=900))
    core.tick(0, (512, 512, 100, 100))
    send(P.Arm(arm=True))
    replies = [p.message for p in dec.feed(core.take_tx())]
    assert P.Ack(P.MsgType.ARM, 2) in replies
    return core, dec, seq


def test_python_commands_drive_the_c_core_and_c_telemetry_decodes_in_python() -> None:
    core, dec, seq = _armed_core()
    core.rx(P.encode(P.Command.from_fraction(-0.5), seq[0]), 1000)
    assert core.tick(5000, (512, 600, 100, 100)) == -16384
    (tel,) = [p.message for p in dec.feed(core.take_tx()) if isinstance(p.message, P.Telemetry)]
    assert tel.adc == (512, 600, 100, 100)
    assert tel.output == -16384 and tel.last_command_seq == seq[0] and tel.time_us == 5000
    assert tel.status & P.Status.ARMED and not tel.faults


def test_corrupt_truncated_and_reordered_frames_are_counted_on_both_sides() -> None:
    good = P.encode(P.Command(value=100), seq=5)
    flipped = bytearray(good)
    flipped[3] ^= 0x40
    assert c_roundtrip(bytes(flipped)) == -3  # CRC mismatch
    assert c_roundtrip(good[:4]) in (-1, -2, -3)  # truncated
    dec = P.StreamDecoder()
    assert dec.feed(bytes(flipped) + good[:4] + b"\x00" + good) != []
    assert dec.stats.crc_errors + dec.stats.framing_errors == 2 and dec.stats.frames == 1
    # Sequence: 6, 8 (one lost), 7 (reordered) on the host side...
    for s in (6, 8, 7):
        dec.feed(P.encode(P.Ack(P.MsgType.ARM, 0), seq=s))
    assert (dec.stats.lost, dec.stats.reordered) == (1, 1)
    # ...and on the device, where the stale command is also not applied.
    core, dec, seq = _armed_core()
    for s, v in ((seq[0] + 1, 1000), (seq[0], 2000)):  # one skipped, then that one late
        core.rx(P.encode(P.Command(value=v), s), 0)
    core.rx(bytes(flipped), 0)
    assert core.tick(5000, (512, 512, 0, 0)) == 1000
    (tel,) = [p.message for p in dec.feed(core.take_tx()) if isinstance(p.message, P.Telemetry)]
    assert (tel.frames_lost, tel.frames_reordered, tel.crc_errors) == (1, 1, 1)


def test_garbage_never_crashes_either_decoder() -> None:
    rng = random.Random(3)
    junk = bytes(rng.randrange(256) for _ in range(20000))
    core = NativeCore(P.Board.NATIVE)
    core.rx(junk, 0)
    dec = P.StreamDecoder()
    dec.feed(junk)
    dec.feed(b"\x01" * 5000 + b"\x00")  # an over-long frame
    assert dec.stats.framing_errors + dec.stats.crc_errors > 0
    assert not core.status & P.Status.ARMED
    core.rx(b"\x00" + P.encode(P.Hello(), 0), 0)  # a lone 0x00 ends the partial frame; both recover
    assert any(isinstance(p.message, P.HelloReply) for p in dec.feed(core.take_tx()))


def test_config_errors_name_the_field_value_and_range() -> None:
    with pytest.raises(ConfigError, match=r"sample_rate_hz = 300 must divide 1000"):
        P.Config(sample_rate_hz=300)
    with pytest.raises(ConfigError, match=r"angle_min_counts, angle_max_counts = 700, 600"):
        P.Config(angle_min_counts=700, angle_max_counts=600)
    with pytest.raises(ConfigError, match=r"actuator command = nan"):
        P.Command.from_fraction(float("nan"))


# -- the emulator over a pty -----------------------------------------------------------

RATE_HZ = 200
PERIOD_S = 1 / RATE_HZ


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    with Emulator() as emu:
        yield emu


@pytest.fixture
def link(emulator: Emulator) -> Iterator[SerialLink]:
    with SerialLink.open(emulator.port) as lk:
        yield lk


def _config(**kw: int) -> P.Config:
    base = dict(
        sample_rate_hz=RATE_HZ,
        angle_min_counts=300,
        angle_max_counts=724,
        rod_min_counts=5,
        rod_max_counts=1018,
        watchdog_ms=50,
    )
    base.update(kw)
    return P.Config(**base)


def _drive(link: SerialLink, fraction: float, duration_s: float) -> list[P.Telemetry]:
    out: list[P.Telemetry] = []
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        link.command(fraction)
        t = link.read_telemetry(0.1)
        if t is not None:
            out.append(t)
    return out


def test_hello_returns_the_versions(link: SerialLink) -> None:
    reply = link.hello()
    assert reply.protocol_version == P.PROTOCOL_VERSION == 1
    assert reply.board == P.Board.EMULATOR and reply.n_channels == 4


def test_commands_move_the_simulated_actuator_in_their_direction(link: SerialLink) -> None:
    link.hello()
    link.configure(_config())
    link.arm()
    start = _drive(link, 0.0, 0.05)[-1].adc
    up = _drive(link, 0.6, 0.3)[-1]
    down = _drive(link, -0.6, 0.3)[-1]
    assert up.output == round(0.6 * P.Q15_FULL) and down.output == -round(0.6 * P.Q15_FULL)
    # Rod extends with a positive command and the elbow follows; both reverse.
    assert (
        up.adc[P.Channel.ROD] > start[P.Channel.ROD] + 50 and up.adc[P.Channel.ELBOW] > start[P.Channel.ELBOW]
    )
    assert down.adc[P.Channel.ROD] < up.adc[P.Channel.ROD] - 50
    assert not up.faults and not down.faults and link.stats.crc_errors == 0


def test_watchdog_zeroes_the_output_within_50_ms_plus_a_sample_and_latches(
    link: SerialLink, emulator: Emulator
) -> None:
    link.hello()
    link.configure(_config())
    link.arm()
    _drive(link, 0.5, 0.2)
    last_seq = link.command(0.5)
    t_sent = time.monotonic()
    seen_us = trip_us = None
    t_trip = 0.0
    while trip_us is None:
        t = link.read_telemetry(0.2)
        assert t is not None, "telemetry stopped"
        if seen_us is None and t.last_command_seq == last_seq:
            seen_us = t.time_us  # the first sample after the last command arrived
        if t.output == 0:
            trip_us, t_trip = t.time_us, time.monotonic()
            assert t.faults == P.Fault.WATCHDOG and t.status & P.Status.FAULT_LATCHED
            assert not t.status & P.Status.ARMED
    assert seen_us is not None
    # Device time: the command arrived within one period before seen_us; the trip is the
    # first sample more than 50 ms after arrival (allowing 3 ms of emulator jitter).
    assert 45_000 - 3_000 <= trip_us - seen_us <= 50_000 + PERIOD_S * 1e6 + 3_000
    assert t_trip - t_sent < 0.050 + PERIOD_S + 0.030  # host-observed, through the pty
    link.poll(0.05)
    assert [f.new_faults for f in link.faults] == [P.Fault.WATCHDOG]
    # Latched: commands no longer move anything, until the host re-arms.
    assert all(t.output == 0 for t in _drive(link, 0.5, 0.15))
    assert emulator.snapshot().voltage_v == 0.0
    link.arm()
    assert _drive(link, 0.5, 0.05)[-1].output == round(0.5 * P.Q15_FULL)


def test_crossing_the_angle_limit_trips_and_rearming_is_refused_outside(link: SerialLink) -> None:
    link.hello()
    link.configure(_config())
    start = link.latest_telemetry()
    assert start is not None
    link.disarm()
    link.configure(_config(angle_max_counts=start.adc[P.Channel.ELBOW] + 15))
    link.arm()
    tel = _drive(link, 1.0, 0.8)
    tripped = [t for t in tel if t.faults]
    assert tripped, "the elbow never crossed its limit"
    assert tripped[0].faults == P.Fault.ANGLE_HIGH and tripped[0].output == 0
    assert all(t.output == 0 for t in tripped)
    with pytest.raises(HardwareError, match=r"NOT_READY.*ANGLE_HIGH"):
        link.arm()


def test_estop_input_trips_and_blocks_arming(link: SerialLink, emulator: Emulator) -> None:
    link.hello()
    link.configure(_config())
    link.arm()
    _drive(link, 0.3, 0.05)
    emulator.estop = True
    tel = _drive(link, 0.3, 0.05)
    assert tel[-1].faults == P.Fault.ESTOP and tel[-1].output == 0
    with pytest.raises(HardwareError, match="ESTOP"):
        link.arm()
    emulator.estop = False
    time.sleep(2 * PERIOD_S)
    link.arm()


def test_version_mismatch_is_refused_cleanly(link: SerialLink) -> None:
    with pytest.raises(HardwareError, match="protocol version mismatch, device speaks 1, host speaks 2"):
        link.request(P.Hello(), version=2)
    assert link.hello().protocol_version == 1  # the device carries on


def test_device_rejects_a_bad_config_the_host_did_not_check(link: SerialLink) -> None:
    link.hello()
    _, body = P.pack(_config())
    bad = bytearray(body)
    bad[0:2] = (7).to_bytes(2, "little")  # sample_rate_hz = 7, built past Config's checks
    cfg = P.unpack(P.MsgType.CONFIG, bytes(bad))
    with pytest.raises(ConfigError, match="BAD_VALUE in field sample_rate_hz"):
        link.request(cfg)


def test_garbage_on_the_port_is_counted_and_the_link_recovers(link: SerialLink) -> None:
    link.hello()
    link.configure(_config())
    rng = random.Random(4)
    link.stream.write(bytes(rng.randrange(1, 256) for _ in range(300)) + b"\x00")
    link.stream.write(P.encode(P.Command(value=1), seq=9999)[:-3] + b"\x00")
    t = None
    for _ in range(5):
        t = link.latest_telemetry(0.1)
    assert t is not None and t.framing_errors + t.crc_errors >= 2
    assert link.hello().protocol_version == 1


def test_cli_emulate_prints_a_port_that_answers_hello() -> None:
    with subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from hamlab.cli import main; raise SystemExit(main())",
            "rig",
            "emulate",
            "--print-port",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    ) as proc:
        try:
            assert proc.stdout is not None
            port = proc.stdout.readline().strip()
            assert Path(port).exists(), port
            with SerialLink.open(port) as lk:
                assert lk.hello().board == P.Board.EMULATOR
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0  # SIGTERM ends it cleanly
