"""Rig files: which hardware a rig is, and how its channels are wired and scaled.

A preset (:mod:`hamlab.params.presets`) says what the rig *is* physically; a rig file says
how the host *reaches* it: the backend, the DAQ device, each sensor's channel and
calibration, the actuator's output, the e-stop line and the heartbeat line that feeds an
external watchdog relay. It is a small TOML file validated like a preset (frozen, strict,
no unknown keys; every error is one line naming the file, the field, the value and the
rule). Built-in rig files live in ``hamlab/rig/rigs/`` and are loaded by name
(``thesis-usb6221``).

Volts are the DAQ's terminal volts; everything the loop sees is SI:

* elbow angle ``θ = sign · (v − mid_v) / volts_per_rad`` (rad about the 45° mid position);
* rod position ``x = (v − retracted_v) / (extended_v − retracted_v) · stroke`` (m from
  fully retracted, the stroke from the preset);
* line pressure ``p = (v − offset_v) · pa_per_v`` (Pa, gauge);
* AO volts ``= clip(polarity · volts_per_command_v · u, min_v, max_v)`` for a command of
  ``u`` actuator-driver volts.

Examples
--------
>>> rf = load_rig_file("thesis-usb6221")
>>> rf.nidaqmx.physical("ai0"), rf.rate_hz
('Dev1/ai0', 200.0)
>>> round(rf.nidaqmx.elbow.angle_rad(rf.nidaqmx.elbow.mid_v + 1.0), 4)
0.8727
"""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Self

from pydantic import AfterValidator, Field, ValidationError, model_validator

from hamlab.errors import ConfigError
from hamlab.params.base import _Params, config_error, is_file, parse_toml, read_toml_file, short
from hamlab.params.models import RigParams

__all__ = [
    "AI_LIMIT_V",
    "AO_LIMIT_V",
    "HEARTBEAT_MIN_PERIODS",
    "ActuatorOutput",
    "AiChannel",
    "ElbowChannel",
    "EstopInput",
    "HeartbeatOutput",
    "NiDaqmxWiring",
    "PressureChannel",
    "RigFile",
    "RodChannel",
    "available_rig_files",
    "load_rig_file",
    "m_series_ai_range_v",
]

#: The largest input range of an M-series analog input (the USB-6221's ranges are
#: ±0.2, ±1, ±5 and ±10 V) and the span of its analog outputs.
AI_LIMIT_V = 10.0
AO_LIMIT_V = 10.0
_M_SERIES_AI_RANGES_V = (0.2, 1.0, 5.0, 10.0)
_AI_BITS = 16
#: The shortest relay timeout a heartbeat may have, in sample periods: the line toggles once
#: a sample, so a relay retriggered by rising edges sees one every two periods, and a third
#: period covers a late sample (the runner's lateness before it counts a missed deadline).
HEARTBEAT_MIN_PERIODS = 3.0


def _pattern(regex: str, what: str) -> AfterValidator:
    compiled = re.compile(regex)

    def check(value: str) -> str:
        if not compiled.fullmatch(value):
            raise ValueError(f"{what}")
        return value

    return AfterValidator(check)


AiName = Annotated[str, _pattern(r"ai(0|[1-9][0-9]{0,2})", "an analog input is 'ai<N>', e.g. 'ai0'")]
AoName = Annotated[str, _pattern(r"ao(0|[1-9][0-9]?)", "an analog output is 'ao<N>', e.g. 'ao0'")]
DiLine = Annotated[
    str,
    _pattern(
        r"port(0|[1-9][0-9]?)/line(0|[1-9][0-9]?)",
        "a digital line is 'port<N>/line<M>', e.g. 'port0/line0'",
    ),
]
DeviceName = Annotated[
    str, _pattern(r"[A-Za-z][A-Za-z0-9_\-]{0,63}", "a DAQmx device name (as in NI MAX), e.g. 'Dev1'")
]
Terminal = Literal["RSE", "NRSE", "DIFF", "PSEUDO_DIFF"]
Volts = Annotated[float, Field(ge=-AI_LIMIT_V, le=AI_LIMIT_V)]
Sign = Literal[1, -1]


def m_series_ai_range_v(min_v: float, max_v: float) -> float:
    """The M-series input range (±V) DAQmx picks for a channel spanning ``[min_v, max_v]``.

    >>> m_series_ai_range_v(0.0, 5.0), m_series_ai_range_v(-0.1, 0.1)
    (5.0, 0.2)
    """
    need = max(abs(min_v), abs(max_v))
    return next(r for r in _M_SERIES_AI_RANGES_V if need <= r + 1e-12)


class AiChannel(_Params):
    """One analog input: channel, terminal configuration and expected range (V)."""

    channel: AiName
    terminal: Terminal = "RSE"
    min_v: Volts
    max_v: Volts

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.min_v < self.max_v:
            raise ValueError(f"min_v ({self.min_v}) must be < max_v ({self.max_v})")
        return self

    @property
    def lsb_v(self) -> float:
        """One code of the 16-bit converter at the range DAQmx will pick."""
        return 2.0 * m_series_ai_range_v(self.min_v, self.max_v) / float(2**_AI_BITS)

    def _within(self, name: str, value: float) -> None:
        if not self.min_v <= value <= self.max_v:
            raise ValueError(f"{name} ({value}) must lie in [min_v, max_v] = [{self.min_v}, {self.max_v}]")


class ElbowChannel(AiChannel):
    """The elbow's angular potentiometer (250° of travel across its supply).

    ``mid_v`` is the wiper's voltage with the elbow at its 45° mid position (θ = 0; set it
    with ``hamlab rig zero``); ``volts_per_rad`` is the pot's supply over its travel (5 V
    over 250° is 1.1459 V/rad); ``sign`` is +1 if the voltage rises as the elbow bends.
    """

    mid_v: Volts
    volts_per_rad: float = Field(gt=0.0, le=100.0)
    sign: Sign = 1

    @model_validator(mode="after")
    def _mid_in_range(self) -> Self:
        self._within("mid_v", self.mid_v)
        return self

    def angle_rad(self, volts: float) -> float:
        return self.sign * (volts - self.mid_v) / self.volts_per_rad

    def volts(self, angle_rad: float) -> float:
        """The inverse of :meth:`angle_rad` (for range checks and tests)."""
        return self.mid_v + self.sign * angle_rad * self.volts_per_rad


class RodChannel(AiChannel):
    """The actuator's feedback potentiometer: its volts at both ends of the stroke."""

    retracted_v: Volts
    extended_v: Volts

    @model_validator(mode="after")
    def _ends(self) -> Self:
        if self.retracted_v == self.extended_v:
            raise ValueError(f"retracted_v and extended_v must differ (both {self.retracted_v})")
        self._within("retracted_v", self.retracted_v)
        self._within("extended_v", self.extended_v)
        return self

    def position_m(self, volts: float, stroke_m: float) -> float:
        return (volts - self.retracted_v) / (self.extended_v - self.retracted_v) * stroke_m


class PressureChannel(AiChannel):
    """A line-pressure transducer: ``offset_v`` at zero gauge, ``pa_per_v`` above it."""

    offset_v: Volts
    pa_per_v: float = Field(gt=0.0)

    def pressure_pa(self, volts: float) -> float:
        return (volts - self.offset_v) * self.pa_per_v


class ActuatorOutput(_Params):
    """The analog output driving the 12 V actuator driver.

    ``volts_per_command_v`` is the driver's input scaling as AO volts per driver output
    volt (a driver taking ±10 V for ±12 V out: 10/12); ``polarity`` is −1 if a positive AO
    voltage retracts the rod. The AO range must contain 0 V, the safe command.
    """

    channel: AoName
    min_v: float = Field(ge=-AO_LIMIT_V, le=AO_LIMIT_V)
    max_v: float = Field(ge=-AO_LIMIT_V, le=AO_LIMIT_V)
    volts_per_command_v: float = Field(gt=0.0, le=100.0)
    polarity: Sign = 1

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not self.min_v < self.max_v:
            raise ValueError(f"min_v ({self.min_v}) must be < max_v ({self.max_v})")
        if not self.min_v <= 0.0 <= self.max_v:
            raise ValueError(f"the AO range [{self.min_v}, {self.max_v}] must contain 0 V, the safe command")
        return self

    def ao_volts(self, command_v: float) -> float:
        """AO volts for a driver command (clipped to the AO range)."""
        v = self.polarity * self.volts_per_command_v * command_v
        return float(min(max(v, self.min_v), self.max_v))

    def command_range_v(self) -> tuple[float, float]:
        """The driver commands the AO range can express."""
        a = self.min_v / (self.polarity * self.volts_per_command_v)
        b = self.max_v / (self.polarity * self.volts_per_command_v)
        return (min(a, b), max(a, b))


class EstopInput(_Params):
    """The e-stop's digital input. ``active_low``: a low line (an open normally-closed loop,
    pulled down by the board) is an e-stop, so a cut wire stops the rig too."""

    line: DiLine
    active_low: bool = True


class HeartbeatOutput(_Params):
    """A digital output the host toggles at every write, feeding an external retriggerable
    watchdog relay (a missing-pulse detector) in the actuator driver's supply.

    The USB-6221 keeps its last AO value if the host dies; the relay is what then stops the
    actuator: it holds the driver's power only while the line keeps toggling, and opens
    ``relay_timeout_s`` after the last edge. The host drives the line low (and stops it) on
    every safe command, so the relay also drops on a trip and at the session's end.
    """

    line: DiLine
    #: The relay's missing-pulse timeout (s): the time from the last toggle to the driver's
    #: power being cut. At least three sample periods (checked against ``rate_hz``).
    relay_timeout_s: float = Field(gt=0.0, le=1.0)


class NiDaqmxWiring(_Params):
    """The ``[nidaqmx]`` table: the device and every channel on it."""

    device: DeviceName
    elbow: ElbowChannel
    rod: RodChannel | None = None
    biceps_pressure: PressureChannel | None = None
    triceps_pressure: PressureChannel | None = None
    actuator: ActuatorOutput
    estop: EstopInput | None = None
    heartbeat: HeartbeatOutput | None = None

    @model_validator(mode="after")
    def _distinct(self) -> Self:
        if self.estop is not None and self.heartbeat is not None and self.estop.line == self.heartbeat.line:
            raise ValueError(
                f"estop.line and heartbeat.line both use {self.estop.line} (the e-stop is an input, "
                "the heartbeat an output: wire them to two lines)"
            )
        taken: dict[str, str] = {}
        for name, ch in self.analog_inputs():
            uses = [ch.channel]
            if ch.terminal == "DIFF":
                # M-series pairs aiN with aiN+8 within each bank of 16 channels.
                n = int(ch.channel[2:])
                if n % 16 >= 8:
                    raise ValueError(
                        f"{name}.channel = {ch.channel!r} cannot be DIFF: the positive inputs of "
                        "differential pairs are ai0-ai7 (ai16-ai23, ...)"
                    )
                uses.append(f"ai{n + 8}")
            for c in uses:
                if c in taken:
                    raise ValueError(f"{taken[c]} and {name} both use {c}")
                taken[c] = name
        return self

    def analog_inputs(self) -> list[tuple[str, AiChannel]]:
        """The wired analog inputs in task order (the elbow first)."""
        out: list[tuple[str, AiChannel]] = [("elbow", self.elbow)]
        for name in ("rod", "biceps_pressure", "triceps_pressure"):
            ch = getattr(self, name)
            if ch is not None:
                out.append((name, ch))
        return out

    def physical(self, channel: str) -> str:
        """The DAQmx physical channel name, e.g. ``'Dev1/ai0'``."""
        return f"{self.device}/{channel}"


class RigFile(_Params):
    """A rig file (see the module docstring)."""

    name: str = Field(min_length=1, max_length=80)
    description: str = ""
    preset: str = Field(default="thesis", min_length=1)
    #: The hardware loop rate. Software-timed USB I/O costs about 1.5-3 ms a sample
    #: (estimate, see :mod:`hamlab.rig.ni`), so 1 kHz is the most it can be asked for.
    rate_hz: float = Field(default=200.0, gt=0.0, le=1000.0)
    backend: Literal["nidaqmx"] = "nidaqmx"
    nidaqmx: NiDaqmxWiring

    @model_validator(mode="after")
    def _heartbeat_outlasts_a_sample(self) -> Self:
        hb = self.nidaqmx.heartbeat
        if hb is not None and hb.relay_timeout_s < HEARTBEAT_MIN_PERIODS * self.period_s:
            raise ValueError(
                f"nidaqmx.heartbeat.relay_timeout_s = {hb.relay_timeout_s} s must be at least "
                f"{HEARTBEAT_MIN_PERIODS:g} sample periods ({HEARTBEAT_MIN_PERIODS * self.period_s:g} s "
                f"at rate_hz = {self.rate_hz:g}): the line toggles once a sample, so the relay would "
                "drop while the loop runs"
            )
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def command_limits_v(self, supply_v: float) -> tuple[float, float]:
        """The driver commands the loop may ask for: ±``supply_v`` (the preset's actuator
        supply), narrowed to what the AO range can express."""
        lo, hi = self.nidaqmx.actuator.command_range_v()
        return (max(-supply_v, lo), min(supply_v, hi))

    def wiring_plan(self, params: RigParams | None = None) -> dict[str, object]:
        """What is wired where, as plain data (for ``hamlab rig wiring`` and run logs).

        With ``params`` (the preset) it adds the rod's metres per volt and the command
        limits the actuator's supply sets.
        """
        stroke_m = None if params is None else params.twin.actuator.stroke_m
        w = self.nidaqmx
        inputs: list[dict[str, object]] = []
        for name, ch in w.analog_inputs():
            row: dict[str, object] = {
                "signal": name,
                "physical_channel": w.physical(ch.channel),
                "terminal": ch.terminal,
                "min_v": ch.min_v,
                "max_v": ch.max_v,
                "device_range_v": m_series_ai_range_v(ch.min_v, ch.max_v),
                "lsb_v": ch.lsb_v,
            }
            if isinstance(ch, ElbowChannel):
                row.update(
                    unit="rad",
                    mid_v=ch.mid_v,
                    volts_per_rad=ch.volts_per_rad,
                    sign=ch.sign,
                    lsb_deg=math.degrees(ch.lsb_v / ch.volts_per_rad),
                    angle_range_deg=[
                        math.degrees(ch.angle_rad(v)) for v in sorted((ch.min_v, ch.max_v), key=ch.angle_rad)
                    ],
                )
            elif isinstance(ch, RodChannel):
                row.update(unit="m", retracted_v=ch.retracted_v, extended_v=ch.extended_v)
                if stroke_m is not None:
                    row["m_per_v"] = stroke_m / (ch.extended_v - ch.retracted_v)
            elif isinstance(ch, PressureChannel):
                row.update(unit="Pa", offset_v=ch.offset_v, pa_per_v=ch.pa_per_v)
            inputs.append(row)
        a = w.actuator
        return {
            "name": self.name,
            "backend": self.backend,
            "device": w.device,
            "preset": self.preset,
            "rate_hz": self.rate_hz,
            "period_s": self.period_s,
            "read": "on-demand (software-timed), all analog inputs in one call",
            "analog_inputs": inputs,
            "actuator": {
                "physical_channel": w.physical(a.channel),
                "min_v": a.min_v,
                "max_v": a.max_v,
                "volts_per_command_v": a.volts_per_command_v,
                "polarity": a.polarity,
                "command_range_v": list(a.command_range_v()),
                "command_limits_v": None
                if params is None
                else list(self.command_limits_v(params.twin.actuator.supply_voltage_v)),
                "safe_v": 0.0,
            },
            "estop": None
            if w.estop is None
            else {"physical_channel": w.physical(w.estop.line), "active_low": w.estop.active_low},
            "heartbeat": None
            if w.heartbeat is None
            else {
                "physical_channel": w.physical(w.heartbeat.line),
                "relay_timeout_s": w.heartbeat.relay_timeout_s,
                "toggles": "once per write; low (stopped) on every safe command",
            },
        }


class SerialLinkParams(_Params):
    """How the host reaches the rig's microcontroller (:mod:`hamlab.rig.serial_rig`)."""

    port: str = Field(min_length=1, max_length=255)
    baud: int = Field(default=1_000_000, ge=9600, le=2_000_000)
    board: Literal["atmega328p"] = "atmega328p"
    watchdog_ms: int = Field(default=50, ge=5, le=1000)


class SerialRigFile(_Params):
    """A rig file for the microcontroller backend: ``backend = "serial"`` and a
    ``[serial]`` table (port, baud, board, the board's command watchdog)."""

    name: str = Field(min_length=1, max_length=80)
    description: str = ""
    preset: str = Field(default="thesis", min_length=1)
    #: The board samples, and the loop runs, at this rate (it must divide 1000 Hz).
    rate_hz: float = Field(default=200.0, gt=0.0, le=1000.0)
    backend: Literal["serial"]
    serial: SerialLinkParams

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def wiring_plan(self, params: RigParams | None = None) -> dict[str, object]:
        s = self.serial
        return {
            "name": self.name,
            "backend": self.backend,
            "preset": self.preset,
            "rate_hz": self.rate_hz,
            "period_s": self.period_s,
            "port": s.port,
            "baud": s.baud,
            "board": s.board,
            "watchdog_ms": s.watchdog_ms,
            "read": "the board's telemetry, one frame per sample (firmware/PROTOCOL.md)",
        }


def available_rig_files() -> list[str]:
    """Names of the built-in rig files."""
    folder = resources.files("hamlab.rig") / "rigs"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_rig_file(path: str | Path) -> RigFile | SerialRigFile:
    """Load and validate a rig file: a built-in name (``"thesis-usb6221"``) or a path.

    A relative ``preset`` path (``preset = "my-rig.toml"``) is resolved against the rig
    file's folder, so that a rig file and its preset can travel together.

    Raises
    ------
    ConfigError
        One line naming the file, the field, the value and the rule it breaks.
    """
    text = str(path)
    folder: Path | None = None
    if not isinstance(path, Path) and not text.endswith(".toml") and text in available_rig_files():
        raw = (resources.files("hamlab.rig") / "rigs" / f"{text}.toml").read_bytes()
        source = f"rig file {text!r}"
        data = parse_toml(raw, source)
    elif not isinstance(path, Path) and not text.endswith(".toml") and not is_file(Path(text)):
        raise ConfigError(
            f"rig file {short(text)} is not a built-in rig file (available: "
            f"{', '.join(available_rig_files())}) nor an existing .toml file"
        )
    else:
        p = Path(text)
        source = text if len(text) <= 80 else short(text)
        data = read_toml_file(p, "rig")
        folder = p.parent
    model: type[RigFile] | type[SerialRigFile] = (
        SerialRigFile if isinstance(data, dict) and data.get("backend") == "serial" else RigFile
    )
    try:
        rig_file = model.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, source) from None
    preset = rig_file.preset
    if folder is not None and preset.endswith(".toml") and not Path(preset).is_absolute():
        rig_file = rig_file.replace(preset=str(folder / preset))
    return rig_file
