"""The NI-DAQmx backend and rig files, without the NI driver.

``nidaqmx.Task`` and its channel collections are replaced by autospecced mocks, so a call
with a wrong signature (a misspelt keyword, a missing argument) fails as it would on the
real API; the driver itself is never loaded.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any
from unittest import mock

import nidaqmx
import numpy as np
import pytest
from click.testing import CliRunner
from nidaqmx.constants import LineGrouping, TerminalConfiguration
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError, DaqReadError, DaqWriteError
from nidaqmx.task.collections import (
    AIChannelCollection,
    AOChannelCollection,
    DIChannelCollection,
    DOChannelCollection,
)

from hamlab.cli.rig_wiring import wiring
from hamlab.control.signals import M_OMEGA, M_PB, M_PT, M_ROD, M_THETA
from hamlab.errors import ConfigError, EStopPressed, HardwareError, LinkLost, RigFault
from hamlab.rig.ni import LINK_LOST_ERRORS, NiDaqRig
from hamlab.rig.rigfile import RigFile, load_rig_file

REAL_TASK = nidaqmx.Task  # before any test patches it
VPR = 5.0 / math.radians(250.0)  # 5 V over the pot's 250 deg

HEAD = """
name = "bench"
rate_hz = 200.0
[nidaqmx]
device = "Dev1"
"""
ELBOW = """
[nidaqmx.elbow]
channel = "ai0"
terminal = "RSE"
min_v = 0.0
max_v = 5.0
mid_v = 2.5
volts_per_rad = {vpr}
sign = {sign}
"""
SENSORS = """
[nidaqmx.rod]
channel = "ai1"
terminal = "DIFF"
min_v = 0.0
max_v = 5.0
retracted_v = 0.5
extended_v = 4.5
[nidaqmx.biceps_pressure]
channel = "ai2"
terminal = "NRSE"
min_v = 0.0
max_v = 5.0
offset_v = 0.5
pa_per_v = 861750.0
[nidaqmx.triceps_pressure]
channel = "ai3"
terminal = "RSE"
min_v = 0.0
max_v = 5.0
offset_v = 0.5
pa_per_v = 861750.0
"""
ACTUATOR = """
[nidaqmx.actuator]
channel = "ao0"
min_v = {ao_min}
max_v = {ao_max}
volts_per_command_v = 0.8333333333333334
polarity = {polarity}
"""
ESTOP = """
[nidaqmx.estop]
line = "port0/line0"
active_low = {active_low}
"""
HEARTBEAT = """
[nidaqmx.heartbeat]
line = "port0/line1"
relay_timeout_s = {relay_timeout_s}
"""


def rig_text(
    *,
    sensors: bool = False,
    estop: bool = True,
    sign: int = 1,
    polarity: int = 1,
    ao_min: float = -10.0,
    ao_max: float = 10.0,
    active_low: str = "true",
    heartbeat_s: float | None = None,
) -> str:
    text = HEAD + ELBOW.format(vpr=VPR, sign=sign)
    if sensors:
        text += SENSORS
    text += ACTUATOR.format(ao_min=ao_min, ao_max=ao_max, polarity=polarity)
    if estop:
        text += ESTOP.format(active_low=active_low)
    if heartbeat_s is not None:
        text += HEARTBEAT.format(relay_timeout_s=heartbeat_s)
    return text


def write_rig(tmp_path: Path, text: str, name: str = "bench.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def make_rig(tmp_path: Path, **kwargs: Any) -> NiDaqRig:
    return NiDaqRig(load_rig_file(write_rig(tmp_path, rig_text(**kwargs))))


class FakeTasks:
    """The tasks the backend creates, each an autospec of ``nidaqmx.Task``."""

    def __init__(self) -> None:
        self.made: list[Any] = []

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        task = mock.create_autospec(REAL_TASK, instance=True)
        # Properties are not specced by create_autospec: spec the collections by hand.
        task.ai_channels = mock.create_autospec(AIChannelCollection, instance=True)
        task.ao_channels = mock.create_autospec(AOChannelCollection, instance=True)
        task.di_channels = mock.create_autospec(DIChannelCollection, instance=True)
        task.do_channels = mock.create_autospec(DOChannelCollection, instance=True)
        self.made.append(task)
        return task

    def of(self, kind: str) -> Any:
        """The task whose ``<kind>_channels`` collection got a channel."""
        method = {
            "ai": "add_ai_voltage_chan",
            "ao": "add_ao_voltage_chan",
            "di": "add_di_chan",
            "do": "add_do_chan",
        }[kind]
        found = [t for t in self.made if getattr(getattr(t, f"{kind}_channels"), method).called]
        assert len(found) == 1, f"expected one {kind} task, got {len(found)}"
        return found[0]

    def ao_values(self) -> list[float]:
        return [c.args[0] for c in self.of("ao").write.call_args_list]

    def heartbeat(self) -> list[bool]:
        return [c.args[0] for c in self.of("do").write.call_args_list]


@pytest.fixture
def tasks(monkeypatch: pytest.MonkeyPatch) -> FakeTasks:
    fake = FakeTasks()
    # An autospec of the class itself: Task(...) with a bad signature fails too.
    monkeypatch.setattr(nidaqmx, "Task", mock.create_autospec(REAL_TASK, side_effect=fake))
    return fake


# -- channels -------------------------------------------------------------------------
def test_channels_are_created_as_the_rig_file_says(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path, sensors=True)
    assert (rig.kind, rig.plant_kind, rig.input_unit) == ("nidaqmx", "twin", "V")
    assert rig.measured == ("theta_rad", "rod_position_m", "biceps_pressure_pa", "triceps_pressure_pa")
    rig.configure()
    assert len(tasks.made) == 3
    ai = tasks.of("ai")
    assert ai.ai_channels.add_ai_voltage_chan.call_args_list == [
        mock.call(
            "Dev1/ai0",
            name_to_assign_to_channel="elbow",
            terminal_config=TerminalConfiguration.RSE,
            min_val=0.0,
            max_val=5.0,
        ),
        mock.call(
            "Dev1/ai1",
            name_to_assign_to_channel="rod",
            terminal_config=TerminalConfiguration.DIFF,
            min_val=0.0,
            max_val=5.0,
        ),
        mock.call(
            "Dev1/ai2",
            name_to_assign_to_channel="biceps_pressure",
            terminal_config=TerminalConfiguration.NRSE,
            min_val=0.0,
            max_val=5.0,
        ),
        mock.call(
            "Dev1/ai3",
            name_to_assign_to_channel="triceps_pressure",
            terminal_config=TerminalConfiguration.RSE,
            min_val=0.0,
            max_val=5.0,
        ),
    ]
    tasks.of("ao").ao_channels.add_ao_voltage_chan.assert_called_once_with(
        "Dev1/ao0", name_to_assign_to_channel="actuator", min_val=-10.0, max_val=10.0
    )
    tasks.of("di").di_channels.add_di_chan.assert_called_once_with(
        "Dev1/port0/line0", name_to_assign_to_lines="estop", line_grouping=LineGrouping.CHAN_PER_LINE
    )
    for task in tasks.made:  # started once, so reads and writes do not start/stop implicitly
        task.start.assert_called_once_with()
    assert tasks.ao_values() == [0.0]  # configure writes the safe command
    rig.close()


def test_the_shipped_rig_file_is_the_thesis_rig(tasks: FakeTasks) -> None:
    rig = NiDaqRig.from_file("thesis-usb6221")
    assert rig.rate_hz == 200.0
    assert rig.input_limits == pytest.approx((-12.0, 12.0))  # the actuator's 12 V supply
    assert rig.measured == ("theta_rad",)
    elbow = rig.rig_file.nidaqmx.elbow
    assert elbow.volts_per_rad * math.radians(250.0) == pytest.approx(5.0)
    # It expects an external watchdog relay on a heartbeat line, and says so at the start.
    heartbeat = rig.rig_file.nidaqmx.heartbeat
    assert heartbeat is not None and (heartbeat.line, heartbeat.relay_timeout_s) == ("port0/line1", 0.05)
    g = rig.guarantees()
    assert g.hardware_watchdog_s == 0.05
    assert (
        "Dev1/port0/line1 cuts the actuator driver's power 50 ms after the host's last command"
        in g.host_stall
    )


# -- reads ------------------------------------------------------------------------------
def test_a_read_is_scaled_to_si(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path, sensors=True)
    with rig:
        stroke = rig.params.twin.actuator.stroke_m
        # 30 deg of flexion, the rod half out, 1 V and 2 V above the transducers' zero.
        tasks.of("ai").read.return_value = [2.5 + VPR * math.radians(30.0), 2.5, 1.5, 2.5]
        tasks.of("di").read.return_value = True
        reading = rig.read()
        tasks.of("ai").read.assert_called_with(timeout=mock.ANY)
    v = reading.values
    assert math.degrees(v[M_THETA]) == pytest.approx(30.0, abs=1e-9)
    assert math.isnan(v[M_OMEGA])  # no sensor gives the rate: the estimator does
    assert v[M_ROD] == pytest.approx(stroke / 2)
    assert v[M_PB] == pytest.approx(861750.0)
    assert v[M_PT] == pytest.approx(2 * 861750.0)
    assert reading.t_s > 0 and np.isfinite(reading.t_s)


@pytest.mark.parametrize(("sign", "degrees"), [(1, -20.0), (-1, 20.0)])
def test_one_channel_read_and_sign(tmp_path: Path, tasks: FakeTasks, sign: int, degrees: float) -> None:
    rig = make_rig(tmp_path, sign=sign)
    with rig:
        # DAQmx returns a bare float, not a list, for a one-channel task.
        tasks.of("ai").read.return_value = 2.5 - VPR * math.radians(20.0)
        tasks.of("di").read.return_value = True
        v = rig.read().values
    assert math.degrees(v[M_THETA]) == pytest.approx(degrees, abs=1e-9)
    assert np.isnan(v[1:]).all()  # nothing else is wired


def test_a_failed_read_is_a_hardware_error(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path)
    with rig:
        tasks.of("ai").read.side_effect = OSError("USB device\nwas removed")
        with pytest.raises(HardwareError, match=r"^nidaqmx: read failed: USB device was removed$") as info:
            rig.read()
        assert not isinstance(info.value, RigFault)  # not a DAQmx error that says the board is gone
    assert tasks.ao_values()[-1] == 0.0


def _daq_error(name: str, where: str = "") -> DaqError:
    """The error DAQmx raises: a DaqReadError from a read, a DaqWriteError from a write."""
    code = getattr(DAQmxErrors, name).value
    message = f"DAQmx says {name.lower()}.\nMore text from the driver."
    if where == "read":
        return DaqReadError(message, code, 0, task_name="_unnamedTask<0>")
    if where == "write":
        return DaqWriteError(message, code, 0, task_name="_unnamedTask<0>")
    return DaqError(message, code, task_name="_unnamedTask<0>")


def test_every_link_lost_error_is_a_daqmx_error_of_this_nidaqmx() -> None:
    assert all(hasattr(DAQmxErrors, name) for name in LINK_LOST_ERRORS)


@pytest.mark.parametrize(
    ("where", "name"),
    [
        ("ai", "PAL_TRANSFER_ABORTED"),  # the USB cable pulled mid-transfer
        ("ai", "SAMPLES_NOT_YET_AVAILABLE"),  # an on-demand read that timed out
        ("di", "DEVICE_REMOVED"),
        ("ao", "PAL_TRANSFER_TIMED_OUT"),
        ("ao", "DEV_CANNOT_BE_ACCESSED"),
    ],
)
def test_a_board_that_is_gone_is_a_lost_link(tmp_path: Path, tasks: FakeTasks, where: str, name: str) -> None:
    what = "write" if where == "ao" else "read"
    with make_rig(tmp_path) as rig:
        getattr(tasks.of(where), what).side_effect = _daq_error(name, what)
        with pytest.raises(LinkLost) as info:
            rig.write(3.0) if where == "ao" else rig.read()
    code = getattr(DAQmxErrors, name).value
    message = str(info.value)
    assert message.startswith(
        f"nidaqmx: {what} failed, the board no longer answers (DAQmx error {code} {name};"
    )
    assert "\n" not in message and info.value.kind == "link"


def test_other_daqmx_errors_stay_hardware_errors(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path) as rig:
        tasks.of("ai").read.side_effect = _daq_error("INVALID_TIMEOUT_VAL", "read")
        with pytest.raises(
            HardwareError, match=r"^nidaqmx: read failed: DAQmx says invalid_timeout_val"
        ) as info:
            rig.read()
        assert not isinstance(info.value, RigFault)


# -- writes -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("polarity", "command", "ao"),
    [
        (1, 6.0, 5.0),  # 10 V of AO per 12 V of driver
        (1, 20.0, 10.0),  # past the 12 V supply: clipped to 12 V -> 10 V
        (1, -30.0, -10.0),
        (-1, 6.0, -5.0),  # polarity flips it
        (-1, 20.0, -10.0),
        (1, math.nan, 0.0),  # not a command: the safe value
    ],
)
def test_writes_are_scaled_clipped_and_signed(
    tmp_path: Path, tasks: FakeTasks, polarity: int, command: float, ao: float
) -> None:
    rig = make_rig(tmp_path, polarity=polarity)
    with rig:
        rig.write(command)
        assert tasks.ao_values()[-1] == pytest.approx(ao)


def test_a_narrow_ao_range_narrows_the_command_limits(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path, ao_min=-2.5, ao_max=5.0)
    assert rig.input_limits == pytest.approx((-3.0, 6.0))
    with rig:
        rig.write(12.0)
        assert tasks.ao_values()[-1] == pytest.approx(5.0)
        rig.write(-12.0)
        assert tasks.ao_values()[-1] == pytest.approx(-2.5)
    # And in the AO's own clip, whatever reaches it (e.g. a direct call).
    assert rig.rig_file.nidaqmx.actuator.ao_volts(100.0) == 5.0


# -- the safe state on every exit path ------------------------------------------------------
def _assert_safe_and_closed(tasks: FakeTasks) -> None:
    assert tasks.ao_values()[-1] == 0.0
    for task in tasks.made:
        task.close.assert_called_once_with()


def test_safe_on_a_normal_exit(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path) as rig:
        rig.write(6.0)
        assert tasks.ao_values()[-1] == pytest.approx(5.0)
    assert rig.state == "finalized"
    _assert_safe_and_closed(tasks)


@pytest.mark.parametrize("error", [RuntimeError("controller bug"), KeyboardInterrupt()])
def test_safe_when_the_with_block_raises(tmp_path: Path, tasks: FakeTasks, error: BaseException) -> None:
    with pytest.raises(type(error)), make_rig(tmp_path) as rig:
        rig.write(-6.0)
        raise error
    _assert_safe_and_closed(tasks)


def test_close_twice_closes_once(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path)
    rig.configure()
    rig.activate()
    rig.write(3.0)
    rig.close()
    rig.close()
    _assert_safe_and_closed(tasks)


def test_close_goes_on_when_the_safe_write_fails(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path)
    rig.configure()
    tasks.of("ao").write.side_effect = OSError("device gone")
    rig.close()  # never raises on the way out
    for task in tasks.made:
        task.close.assert_called_once_with()


def test_a_failed_setup_closes_what_it_opened(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path)
    real = tasks.__call__

    def second_fails(*args: Any, **kwargs: Any) -> Any:
        task = real(*args, **kwargs)
        if len(tasks.made) == 2:
            task.ao_channels.add_ao_voltage_chan.side_effect = OSError("Device identifier is invalid")
        return task

    nidaqmx.Task.side_effect = second_fails  # type: ignore[attr-defined]
    with pytest.raises(HardwareError, match=r"^nidaqmx: cannot set up the tasks: Device identifier"):
        rig.__enter__()
    assert len(tasks.made) == 2
    for task in tasks.made:
        task.close.assert_called_once_with()


# -- the e-stop -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("active_low", "line", "estop"),
    [("true", False, True), ("true", True, False), ("false", True, True), ("false", False, False)],
)
def test_the_estop_line_ends_the_run(
    tmp_path: Path, tasks: FakeTasks, active_low: str, line: bool, estop: bool
) -> None:
    rig = make_rig(tmp_path, active_low=active_low)
    rig.configure()
    tasks.of("di").read.return_value = active_low == "true"  # released
    rig.activate()
    tasks.of("ai").read.return_value = 2.5
    rig.write(6.0)
    tasks.of("di").read.return_value = line
    if estop:
        with pytest.raises(EStopPressed) as info:
            rig.read()
        assert str(info.value) == (
            "nidaqmx: e-stop on Dev1/port0/line0 pressed (or its loop open): the output is at 0 V "
            "and stays there until a new session (releasing it does not restart the actuator)"
        )
        assert info.value.kind == "estop"
    else:
        assert rig.read().values[M_THETA] == pytest.approx(0.0)
    assert rig.estop_active is estop
    # Zeroed by the read that saw it, before it raised.
    assert tasks.ao_values()[-1] == pytest.approx(0.0 if estop else 5.0)
    rig.write(6.0)
    assert tasks.ao_values()[-1] == pytest.approx(0.0 if estop else 5.0)
    rig.close()
    _assert_safe_and_closed(tasks)


def test_an_estop_latches_until_a_new_session(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path) as rig:
        tasks.of("ai").read.return_value = 2.5
        rig.write(6.0)
        tasks.of("di").read.return_value = False  # pressed (or a cut wire)
        with pytest.raises(EStopPressed):
            rig.read()
        tasks.of("di").read.return_value = True  # released
        with pytest.raises(EStopPressed, match="pressed earlier in this session"):
            rig.read()
        assert (rig.estop_active, rig.estop_latched) == (False, True)
        rig.write(6.0)
        assert tasks.ao_values()[-1] == 0.0
    # A new session (a new backend) starts clear.
    tasks.made.clear()
    with make_rig(tmp_path) as rig:
        tasks.of("ai").read.return_value = 2.5
        tasks.of("di").read.return_value = True
        rig.read()
        rig.write(6.0)
        assert tasks.ao_values()[-1] == pytest.approx(5.0)


def test_an_estop_pressed_before_activation_is_read_and_refuses_to_arm(
    tmp_path: Path, tasks: FakeTasks
) -> None:
    rig = make_rig(tmp_path)
    rig.configure()
    tasks.of("ai").read.return_value = 2.5
    tasks.of("di").read.return_value = False
    # Inactive: the reading comes back (``hamlab rig zero`` with the e-stop pressed) ...
    assert rig.read().values[M_THETA] == pytest.approx(0.0) and rig.estop_latched
    # ... and activation is refused, whatever the line now says.
    tasks.of("di").read.return_value = True
    with pytest.raises(
        EStopPressed, match="e-stop on Dev1/port0/line0 pressed earlier in this session: the rig cannot"
    ):
        rig.activate()
    assert rig.state == "inactive"
    rig.close()
    _assert_safe_and_closed(tasks)


def test_activation_reads_the_estop_line(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path)
    rig.configure()
    tasks.of("di").read.return_value = False
    with pytest.raises(EStopPressed, match="pressed \\(or its loop open\\): the rig cannot be activated"):
        rig.activate()
    rig.close()
    assert tasks.ao_values() and set(tasks.ao_values()) == {0.0}


# -- the heartbeat and what the rig promises -------------------------------------------------
def test_the_heartbeat_toggles_at_every_write_and_stops_low(tmp_path: Path, tasks: FakeTasks) -> None:
    rig = make_rig(tmp_path, heartbeat_s=0.05)
    rig.configure()
    assert len(tasks.made) == 4
    do = tasks.of("do")
    do.do_channels.add_do_chan.assert_called_once_with(
        "Dev1/port0/line1", name_to_assign_to_lines="heartbeat", line_grouping=LineGrouping.CHAN_PER_LINE
    )
    do.start.assert_called_once_with()
    assert tasks.heartbeat() == [False]  # configure's safe command: low, the relay open
    rig.activate()
    for _ in range(3):
        rig.write(3.0)
    assert tasks.heartbeat() == [False, True, False, True]
    do.write.assert_called_with(True, timeout=mock.ANY)
    rig.safe()  # a trip: 0 V and the heartbeat stopped low, so the relay drops
    assert tasks.ao_values()[-1] == 0.0 and tasks.heartbeat()[-1] is False
    rig.write(3.0)
    assert tasks.heartbeat()[-1] is True  # commanding again beats again
    rig.close()
    assert tasks.heartbeat()[-1] is False and not rig.heartbeat_level
    _assert_safe_and_closed(tasks)


def test_the_heartbeat_stops_with_an_estop_and_with_a_failed_write(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path, heartbeat_s=0.05) as rig:
        tasks.of("ai").read.return_value = 2.5
        rig.write(3.0)
        beats = len(tasks.heartbeat())
        tasks.of("ao").write.side_effect = OSError("device gone")
        with pytest.raises(HardwareError, match="nidaqmx: write failed: device gone"):
            rig.write(3.0)
        assert len(tasks.heartbeat()) == beats  # no beat for a command that did not go out
        tasks.of("ao").write.side_effect = None
        tasks.of("di").read.return_value = False
        with pytest.raises(EStopPressed):
            rig.read()
        rig.write(3.0)
        rig.write(3.0)
        assert tasks.heartbeat()[beats:] == [False, False, False]  # the e-stop's safe(), then two writes


def test_a_failed_heartbeat_write_is_an_error(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path, heartbeat_s=0.05) as rig:
        tasks.of("do").write.side_effect = _daq_error("PAL_TRANSFER_ABORTED", "write")
        with pytest.raises(LinkLost, match=r"^nidaqmx: heartbeat write failed, the board no longer answers"):
            rig.write(3.0)


def test_guarantees_say_what_stops_the_actuator_when_the_host_dies(tmp_path: Path, tasks: FakeTasks) -> None:
    bare = make_rig(tmp_path, estop=False).guarantees()
    assert bare.hardware_watchdog_s is None
    assert bare.host_stall.startswith(
        "NOTHING stops the actuator if the host dies: the USB-6221's analog output"
    )
    assert bare.estop.startswith("not wired to the DAQ")
    relay = NiDaqRig(
        load_rig_file(write_rig(tmp_path, rig_text(heartbeat_s=0.08), "relay.toml"))
    ).guarantees()
    assert relay.hardware_watchdog_s == 0.08
    assert "heartbeat line Dev1/port0/line1 cuts the actuator driver's power 80 ms after" in relay.host_stall
    assert relay.estop.startswith("observed by the host on Dev1/port0/line0")
    assert "heartbeat stopped low" in relay.safe_stop
    assert relay.to_dict()["hardware_watchdog_s"] == 0.08


# -- the pre-flight (hamlab rig check) ----------------------------------------------------------
def _wired(tasks: FakeTasks, *, estop_line: bool = True) -> None:
    """Every task made from now reads 2.5 V (the elbow at mid) and ``estop_line`` (True:
    a closed e-stop loop, released)."""
    made = tasks.__call__

    def make(*args: Any, **kwargs: Any) -> Any:
        task = made(*args, **kwargs)
        task.read.return_value = 2.5 if len(tasks.made) == 1 else estop_line  # the AI task is made first
        return task

    nidaqmx.Task.side_effect = make  # type: ignore[attr-defined]


def test_rig_check_keeps_the_heartbeat_beating_until_the_end(
    tasks: FakeTasks, capsys: pytest.CaptureFixture[str]
) -> None:
    from hamlab.cli import main

    _wired(tasks)
    argv = ["rig", "check", "--backend", "nidaqmx", "--rate", "100", "--controller", "pid", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True
    rate = next(c for c in out["checks"] if c["check"].startswith("loop rate"))
    assert rate["check"] == "loop rate 100 Hz can be held"
    assert rate["detail"].startswith("200 samples of read + estimate + pid + write: p50 ")
    assert out["guarantees"]["hardware_watchdog_s"] == 0.05  # the shipped rig file's relay
    # The relay stays closed through the checks: the line toggles at every write and goes
    # low only at the end (configure's safe command, then the closing ones).
    beats = tasks.heartbeat()
    assert beats[0] is False  # configure's safe command
    first_repeat = next(i for i in range(1, len(beats)) if beats[i] == beats[i - 1])
    assert first_repeat > 200  # hundreds of edges, then the stop
    last_beat = max(i for i, level in enumerate(beats) if level)
    assert last_beat < len(beats) - 1 and not any(beats[last_beat + 1 :])
    assert set(tasks.ao_values()) == {0.0}  # the pre-flight writes the safe command only


def test_rig_check_with_the_estop_pressed_fails_naming_it(
    tasks: FakeTasks, capsys: pytest.CaptureFixture[str]
) -> None:
    from hamlab.cli import main

    _wired(tasks, estop_line=False)  # pressed, or its loop cut
    assert main(["rig", "check", "--backend", "nidaqmx"]) == 1
    out = capsys.readouterr().out
    assert "FAIL no rig fault during the checks: estop: nidaqmx: e-stop on Dev1/port0/line0 pressed" in out
    assert "if the host stalls: the external watchdog relay on the heartbeat line Dev1/port0/line1" in out
    assert set(tasks.ao_values()) == {0.0} and set(tasks.heartbeat()) == {False}


# -- rig files ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("speed = 3\n" + rig_text(), "unknown field 'speed'"),
        (
            rig_text().replace('terminal = "RSE"', 'terminal = "SE"'),
            "field 'nidaqmx.elbow.terminal' = 'SE' is invalid",
        ),
        (rig_text().replace("max_v = 5.0", "max_v = 0.0"), "min_v (0.0) must be < max_v (0.0)"),
        (rig_text(ao_min=1.0), "must contain 0 V, the safe command"),
        (
            rig_text(sensors=True).replace('channel = "ai3"', 'channel = "ai2"'),
            "biceps_pressure and triceps_pressure both use ai2",
        ),
        (
            rig_text(sensors=True).replace('channel = "ai3"', 'channel = "ai9"'),
            "rod and triceps_pressure both use ai9",
        ),
        (rig_text().replace('"ao0"', '"dac0"'), "an analog output is 'ao<N>'"),
        (
            rig_text(heartbeat_s=0.01),
            "nidaqmx.heartbeat.relay_timeout_s = 0.01 s must be at least 3 sample periods (0.015 s at "
            "rate_hz = 200)",
        ),
        (rig_text(heartbeat_s=2.0), "field 'nidaqmx.heartbeat.relay_timeout_s' = 2.0 is invalid"),
        (
            rig_text(heartbeat_s=0.05).replace('line = "port0/line1"', 'line = "port0/line0"'),
            "estop.line and heartbeat.line both use port0/line0",
        ),
        (
            rig_text(heartbeat_s=0.05).replace('line = "port0/line1"', 'line = "PFI1"'),
            "field 'nidaqmx.heartbeat.line' = 'PFI1' is invalid: a digital line is 'port<N>/line<M>'",
        ),
        (rig_text().replace("rate_hz = 200.0", "rate_hz = 200"), None),  # an integer rate is fine
    ],
)
def test_bad_rig_files_give_one_line(tmp_path: Path, text: str, expected: str | None) -> None:
    path = write_rig(tmp_path, text)
    if expected is None:
        assert load_rig_file(path).rate_hz == 200.0
        return
    with pytest.raises(ConfigError) as info:
        load_rig_file(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert expected in message


def test_a_non_utf8_rig_file_gives_one_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(rig_text().replace('"bench"', '"b\u00e9nch"').encode("latin-1"))
    with pytest.raises(ConfigError, match=r"not a UTF-8 text file") as info:
        load_rig_file(path)
    assert "\n" not in str(info.value)


def test_unknown_rig_file_names_the_builtins() -> None:
    with pytest.raises(
        ConfigError, match=r"not a built-in rig file \(available: thesis-uno, thesis-usb6221\)"
    ):
        load_rig_file("no-such-rig")


def test_elbow_range_must_hold_the_joint_range(tmp_path: Path, tasks: FakeTasks) -> None:
    # mid at 0.5 V: -45 deg would read -0.4 V, below the channel's 0 V.
    rf = load_rig_file(write_rig(tmp_path, rig_text().replace("mid_v = 2.5", "mid_v = 0.5")))
    with pytest.raises(ConfigError, match=r"joint limit -45.0 deg reads -0.400 V"):
        NiDaqRig(rf)


def test_a_relative_preset_is_found_beside_the_rig_file(tmp_path: Path, tasks: FakeTasks) -> None:
    (tmp_path / "heavy.toml").write_text("[joint]\nload_mass_kg = 2.0\n", encoding="utf-8")
    rf = load_rig_file(
        write_rig(tmp_path, rig_text().replace('name = "bench"', 'name = "bench"\npreset = "heavy.toml"'))
    )
    assert Path(rf.preset) == tmp_path / "heavy.toml"
    assert isinstance(rf, RigFile)
    assert NiDaqRig(rf).params.joint.load_mass_kg == 2.0


# -- without nidaqmx ---------------------------------------------------------------------------
def test_without_nidaqmx_the_backend_says_how_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rf = load_rig_file(write_rig(tmp_path, rig_text()))
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(HardwareError) as info:
        NiDaqRig(rf)
    assert str(info.value) == "the NI-DAQmx backend needs the nidaqmx package: pip install 'hamlab[nidaqmx]'"


# -- hamlab rig wiring -------------------------------------------------------------------------
def test_rig_wiring_json_is_one_object(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # needs no driver, no nidaqmx
    path = write_rig(tmp_path, rig_text(sensors=True))
    result = CliRunner().invoke(wiring, ["--rig-file", str(path), "--json"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert len(lines) == 1
    plan = json.loads(lines[0])
    assert plan["rate_hz"] == 200.0
    assert [r["physical_channel"] for r in plan["analog_inputs"]] == [
        "Dev1/ai0",
        "Dev1/ai1",
        "Dev1/ai2",
        "Dev1/ai3",
    ]
    assert plan["actuator"]["command_limits_v"] == pytest.approx([-12.0, 12.0])
    assert plan["estop"] == {"physical_channel": "Dev1/port0/line0", "active_low": True}
    assert plan["heartbeat"] is None


def test_the_wiring_plan_names_the_heartbeat(tmp_path: Path) -> None:
    plan = load_rig_file(write_rig(tmp_path, rig_text(heartbeat_s=0.05))).wiring_plan()
    heartbeat = plan["heartbeat"]
    assert isinstance(heartbeat, dict)
    assert (heartbeat["physical_channel"], heartbeat["relay_timeout_s"]) == ("Dev1/port0/line1", 0.05)


def test_rig_wiring_text_shows_the_plan_in_degrees() -> None:
    result = CliRunner().invoke(wiring, [])
    assert result.exit_code == 0, result.output
    assert "Dev1/ai0" in result.output and "200 Hz" in result.output
    assert "0.0076 deg/code" in result.output
    assert "not wired (NaN in the readings): rod, biceps_pressure, triceps_pressure" in result.output
