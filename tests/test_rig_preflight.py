"""The pre-flight (:mod:`hamlab.rig.preflight`): it keeps a board's watchdog fed while it
checks, refuses a loop rate the machine cannot hold (with the numbers), reports a rig
fault as a failed check. (``hamlab rig check`` on the NI backend, the heartbeat kept
beating through it: tests/test_rig_ni.py.)

The bench rig below is a backend of a few lines whose costs and faults are set by the
test, so that what is checked does not depend on the machine's load: a read that sleeps
2 ms costs at least 2 ms on any machine. The emulator test is the bug this module fixed:
``hamlab rig check`` against the serial board always ended in its WATCHDOG trip.
"""

from __future__ import annotations

import re
import threading
import time
from unittest import mock

import numpy as np
import pytest

from hamlab import load_preset
from hamlab.control.base import Controller
from hamlab.control.registry import make_controller
from hamlab.control.signals import M_ROD, M_THETA, N_SIGNALS
from hamlab.errors import ConfigError, EStopPressed, HardwareError
from hamlab.params import RigParams
from hamlab.rig import preflight as pf
from hamlab.rig.base import Guarantees, Rig, RigReading
from hamlab.rig.preflight import FEED_FRACTION, preflight, zero_offset_rad

ROD_M_PER_V_S = 0.004  # the bench actuator's rod speed per volt (m/s per V)

#: Wall-clock tests (pytest -m "not realtime" leaves them out).
pytestmark = pytest.mark.realtime


class BenchRig(Rig):
    """A twin in volts: the rod integrates the command, the elbow follows the rod.

    ``read_s`` is how long a read takes (a sleep), ``watchdog_s`` the hardware watchdog it
    declares, ``fault_at`` the read (1-based) that raises ``fault``. ``events`` is what
    the backend saw: ``"w"`` for a write, ``"r"`` for a read, ``"activate"``.
    """

    kind = "bench"

    def __init__(
        self,
        params: RigParams,
        *,
        read_s: float = 0.0,
        watchdog_s: float | None = 0.05,
        fault_at: int = 0,
        fault: Exception | None = None,
    ) -> None:
        super().__init__(
            params,
            plant_kind="twin",
            input_unit="V",
            input_limits=(-12.0, 12.0),
            measured=("theta_rad", "rod_position_m"),
            rate_hz=200.0,
        )
        self.read_s = read_s
        self.watchdog_s = watchdog_s
        self.fault_at = fault_at
        self.fault = fault
        self.events: list[str] = []
        self.reads = 0
        self._rod_m = 0.03
        self._command = 0.0
        self._t = time.monotonic()

    def guarantees(self) -> Guarantees:
        return Guarantees("a bench watchdog", self.watchdog_s, "not wired", "0 V")

    def _advance(self) -> None:
        now = time.monotonic()
        self._rod_m += ROD_M_PER_V_S * self._command * (now - self._t)
        self._t = now

    def _configure(self) -> None:
        self._t = time.monotonic()

    def _activate(self) -> None:
        self.events.append("activate")

    def _read(self) -> RigReading:
        self.reads += 1
        if self.fault is not None and self.reads == self.fault_at:
            raise self.fault
        if self.read_s > 0:
            time.sleep(self.read_s)
        self._advance()
        if self.state == "active":
            self.events.append("r")
        values = np.full(N_SIGNALS, np.nan)
        values[M_ROD] = self._rod_m
        values[M_THETA] = 5.0 * (self._rod_m - 0.03)
        return RigReading(time.monotonic(), values)

    def _write(self, command: float) -> None:
        self._advance()
        self._command = command
        if self.state == "active":
            self.events.append("w")


@pytest.fixture
def bench(rig: RigParams) -> BenchRig:
    return BenchRig(rig)


def _rows(checks: list[tuple[str, bool, str]]) -> dict[str, tuple[bool, str]]:
    return {name: (ok, detail) for name, ok, detail in checks}


def test_every_check_passes_on_a_healthy_rig_and_it_is_left_safe(bench: BenchRig) -> None:
    bench.configure()
    checks = preflight(bench, rate_hz=20.0)  # a 25 ms budget: the bench's samples take microseconds
    assert all(ok for _, ok, _ in checks), checks
    assert [name for name, _, _ in checks] == [
        "angle readings finite",
        "angle inside the limits",
        "actuator answers a test pulse in the right direction",
        "angle reading not frozen",
        "loop rate 20 Hz can be held",
    ]
    assert bench.state == "active" and bench.last_command == 0.0
    bench.close()


def test_every_read_while_active_follows_a_write(bench: BenchRig) -> None:
    """The serial board trips when no command arrives within its 50 ms watchdog: the
    pre-flight must command between reads, not only read and sleep."""
    bench.configure()
    preflight(bench, rate_hz=20.0)
    events = bench.events
    assert events[0] == "activate" and events.count("r") > 200
    unfed = [i for i in range(1, len(events)) if events[i] == "r" and events[i - 1] != "w"]
    assert unfed == [], f"{len(unfed)} reads with no command before them"
    bench.close()


def test_no_pause_is_longer_than_a_fraction_of_the_hardware_watchdog(
    rig: RigParams, monkeypatch: pytest.MonkeyPatch
) -> None:
    slept: list[float] = []
    real_sleep = time.sleep

    def sleep(seconds: float) -> None:
        slept.append(seconds)
        real_sleep(seconds)

    monkeypatch.setattr(pf.time, "sleep", sleep)
    fast = BenchRig(rig, watchdog_s=0.005)  # a 5 ms watchdog: pauses of at most 1 ms
    fast.configure()
    checks = preflight(fast, rate_hz=20.0)
    fast.close()
    assert all(ok for _, ok, _ in checks), checks
    assert slept and max(slept) <= FEED_FRACTION * 0.005
    slept.clear()
    fast = BenchRig(rig, watchdog_s=0.005)
    fast.configure()
    zero_offset_rad(fast)
    fast.close()
    assert slept and max(slept) <= FEED_FRACTION * 0.005


def test_a_rate_the_machine_cannot_hold_is_refused_with_its_numbers(rig: RigParams) -> None:
    slow = BenchRig(rig, read_s=0.002)  # every read takes at least 2 ms
    slow.configure()
    ok, detail = _rows(preflight(slow, rate_hz=1000.0))["loop rate 1000 Hz can be held"]
    slow.close()
    assert not ok
    m = re.fullmatch(
        r"200 samples of read \+ estimate \+ write: p50 (\S+) ms, p99 (\S+) ms, max (\S+) ms; "
        r"1000 Hz allows p99 <= 0\.500 ms \(half the 1\.000 ms period\); lower the rate",
        detail,
    )
    assert m is not None, detail
    p50, p99, worst = (float(x) for x in m.groups())
    assert 2.0 <= p50 <= p99 <= worst


def test_the_rate_check_times_a_copy_of_the_controller(bench: BenchRig, rig: RigParams) -> None:
    ctrl = make_controller("pid", rig, "twin")
    state = ctrl.state_vector.copy()
    bench.configure()
    ok, detail = _rows(preflight(bench, rate_hz=20.0, controller=ctrl))["loop rate 20 Hz can be held"]
    bench.close()
    assert ok and detail.startswith("200 samples of read + estimate + pid + write: p50 ")
    np.testing.assert_array_equal(ctrl.state_vector, state)  # the caller's controller was not stepped
    assert ctrl.sample_period_s == 1e-3  # nor re-timed


def test_a_configured_rig_is_activated_after_the_parts_are_warm(bench: BenchRig, rig: RigParams) -> None:
    order: list[str] = []
    bench.events = order  # the rig appends "activate" to the same list
    ctrl = make_controller("pid", rig, "twin")
    warm_up = Controller.warm_up

    def recorded(self: Controller) -> None:
        order.append("warm_up")
        warm_up(self)

    bench.configure()
    with mock.patch.object(type(ctrl), "warm_up", recorded):
        preflight(bench, rate_hz=20.0, controller=ctrl)
    bench.close()
    assert order[:2] == ["warm_up", "activate"]


def test_an_active_rig_is_kept_commanded_while_the_parts_warm_up(bench: BenchRig, rig: RigParams) -> None:
    """What cannot come before the activation is fed by a helper thread: here the
    controller's warm-up lasts until the rig has seen three commands."""
    fed = threading.Event()
    writes: list[float] = []
    write = bench._write

    def counted(command: float) -> None:
        write(command)
        writes.append(command)
        if len(writes) >= 3:
            fed.set()

    bench._write = counted  # type: ignore[method-assign]
    ctrl = make_controller("pid", rig, "twin")

    def slow_warm_up(self: Controller) -> None:
        assert fed.wait(10.0), "no command reached the rig while the controller warmed up"

    bench.configure()
    bench.activate()
    with mock.patch.object(type(ctrl), "warm_up", slow_warm_up):
        checks = preflight(bench, rate_hz=20.0, controller=ctrl)
    bench.close()
    assert all(ok for _, ok, _ in checks), checks


def test_a_rig_fault_is_a_failed_check_and_the_rig_is_left_safe(rig: RigParams) -> None:
    pressed = BenchRig(rig, fault_at=10, fault=EStopPressed("bench: e-stop pressed"))
    pressed.configure()
    checks = preflight(pressed, rate_hz=20.0)
    assert checks[-1] == ("no rig fault during the checks", False, "estop: bench: e-stop pressed")
    assert len(checks) == 1  # it ended at the fault: the first checks had not finished
    assert pressed.last_command == 0.0
    pressed.close()
    broken = BenchRig(rig, fault_at=10, fault=HardwareError("bench: a bug"))
    broken.configure()
    with pytest.raises(HardwareError, match="bench: a bug"):  # not a declared fault: raised
        preflight(broken, rate_hz=20.0)
    assert broken.last_command == 0.0
    broken.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rate_hz": 0.0}, r"pre-flight rate_hz = 0\.0: expected a loop rate > 0 Hz"),
        ({"rate_hz": float("nan")}, r"pre-flight rate_hz = nan"),
        ({"samples": 1}, r"pre-flight samples = 1: expected an integer >= 2"),
    ],
)
def test_bad_arguments_are_one_line(bench: BenchRig, kwargs: dict[str, float], match: str) -> None:
    bench.configure()
    with pytest.raises(ConfigError, match=match):
        preflight(bench, **kwargs)  # type: ignore[arg-type]
    bench.close()


def test_an_unconfigured_rig_is_refused(bench: BenchRig) -> None:
    with pytest.raises(
        HardwareError, match="the bench rig is 'unconfigured'; it must be configured or active"
    ):
        preflight(bench)
    with pytest.raises(HardwareError, match="rig zero: the bench rig is 'unconfigured'; configure it first"):
        zero_offset_rad(bench)


# -- against the serial board's emulator -----------------------------------------------------
def test_preflight_against_the_serial_emulator_passes_without_a_watchdog_trip() -> None:
    pytest.importorskip("serial", reason="the emulator is opened with pyserial (hamlab[test])")
    from hamlab.rig.emulator import Emulator
    from hamlab.rig.serial_rig import SerialRig

    params = load_preset("thesis")
    with Emulator(params) as emu:
        # A 250 ms read timeout, as the serial tests use: the in-process emulator shares a
        # loaded machine with the test.
        board = SerialRig(emu.port, params, telemetry_timeout_s=0.25)
        board.configure()
        try:
            # The board samples at 200 Hz; the loop rate checked is 50 Hz (a 10 ms budget),
            # so a loaded machine's scheduling does not decide the outcome.
            checks = preflight(
                board, rate_hz=50.0, controller=make_controller("backstepping", params, "twin")
            )
            assert board.device_faults == ()
            assert board.state == "active" and emu.snapshot().output_q15 == 0
        finally:
            board.close()
    assert all(ok for _, ok, _ in checks), checks
    rows = _rows(checks)
    assert rows["actuator answers a test pulse in the right direction"][0]
    # The reads' wait for the board's next sample is idle time, said and left out.
    assert "left out: the reads' wait for the board's samples" in rows["loop rate 50 Hz can be held"][1]
