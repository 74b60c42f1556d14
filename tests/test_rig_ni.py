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
from nidaqmx.task.collections import AIChannelCollection, AOChannelCollection, DIChannelCollection

from hamlab.cli.rig_wiring import wiring
from hamlab.control.signals import M_OMEGA, M_PB, M_PT, M_ROD, M_THETA
from hamlab.errors import ConfigError, HardwareError
from hamlab.rig.ni import NiDaqRig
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


def rig_text(
    *,
    sensors: bool = False,
    estop: bool = True,
    sign: int = 1,
    polarity: int = 1,
    ao_min: float = -10.0,
    ao_max: float = 10.0,
    active_low: str = "true",
) -> str:
    text = HEAD + ELBOW.format(vpr=VPR, sign=sign)
    if sensors:
        text += SENSORS
    text += ACTUATOR.format(ao_min=ao_min, ao_max=ao_max, polarity=polarity)
    if estop:
        text += ESTOP.format(active_low=active_low)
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
        self.made.append(task)
        return task

    def of(self, kind: str) -> Any:
        """The task whose ``<kind>_channels`` collection got a channel."""
        method = {"ai": "add_ai_voltage_chan", "ao": "add_ao_voltage_chan", "di": "add_di_chan"}[kind]
        found = [t for t in self.made if getattr(getattr(t, f"{kind}_channels"), method).called]
        assert len(found) == 1, f"expected one {kind} task, got {len(found)}"
        return found[0]

    def ao_values(self) -> list[float]:
        return [c.args[0] for c in self.of("ao").write.call_args_list]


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
        with pytest.raises(HardwareError, match=r"^nidaqmx: read failed: USB device was removed$"):
            rig.read()
    assert tasks.ao_values()[-1] == 0.0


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
def test_the_estop_line_is_reported(
    tmp_path: Path, tasks: FakeTasks, active_low: str, line: bool, estop: bool
) -> None:
    with make_rig(tmp_path, active_low=active_low) as rig:
        tasks.of("ai").read.return_value = 2.5
        tasks.of("di").read.return_value = line
        reading = rig.read()
        assert rig.estop_active is estop
        assert reading.values[M_THETA] == pytest.approx(0.0)  # the reading still comes back
        rig.write(6.0)
        assert tasks.ao_values()[-1] == pytest.approx(0.0 if estop else 5.0)


def test_an_estop_latches_until_a_new_session(tmp_path: Path, tasks: FakeTasks) -> None:
    with make_rig(tmp_path) as rig:
        tasks.of("ai").read.return_value = 2.5
        rig.write(6.0)
        tasks.of("di").read.return_value = False  # pressed (or a cut wire)
        rig.read()
        assert tasks.ao_values()[-1] == 0.0  # zeroed at the read, not at the next write
        tasks.of("di").read.return_value = True  # released
        rig.read()
        assert (rig.estop_active, rig.estop_latched) == (False, True)
        rig.write(6.0)
        assert tasks.ao_values()[-1] == 0.0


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


def test_rig_wiring_text_shows_the_plan_in_degrees() -> None:
    result = CliRunner().invoke(wiring, [])
    assert result.exit_code == 0, result.output
    assert "Dev1/ai0" in result.output and "200 Hz" in result.output
    assert "0.0076 deg/code" in result.output
    assert "not wired (NaN in the readings): rod, biceps_pressure, triceps_pressure" in result.output
