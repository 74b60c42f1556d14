"""The NI-DAQmx backend: the thesis rig on an NI USB-6221, as LabVIEW drove it.

Three DAQmx tasks, created by :meth:`NiDaqRig.configure` from a rig file
(:mod:`hamlab.rig.rigfile`): one analog-input task holding every wired sensor (the
elbow's potentiometer first, then the rod's feedback pot and the two line pressures), one
analog-output task for the actuator driver's command, and one digital-input task for the
e-stop line. The tasks are started once, explicitly, so that a read or a write is one
transfer and not an implicit start, transfer and stop.

How the loop reads, and what it costs
-------------------------------------
The USB-6221 is a USB M-series board: it has no hardware-timed single-point mode (that
needs PCI/PXI M-series), so there is no board clock pacing a one-sample-in, one-sample-out
loop. Each sample is therefore software-timed and on demand: :meth:`_read` takes one
sample of every analog input in a single ``task.read()`` and one of the e-stop line, and
:meth:`_write` is one ``task.write()``. The host's wall clock (the runner) paces the loop.

Latency, as estimates (not measured here; time your own board): one USB round trip is
about 0.5-1 ms, so a sample costs about 1.5-3 ms (AI read, DI read, AO write), with
jitter of up to about a millisecond more from USB scheduling and the OS. The angle is
therefore 0.5-1 ms old when the controller sees it, and the command reaches the output
0.5-1 ms after it is computed. The default rate, 200 Hz, leaves that in a 5 ms period
(the shipped rig file argues the number).

The alternative, not implemented: a clocked, continuous AI buffer (e.g. 10 kHz) read to
its most recent samples each period (``in_stream.relative_to = MOST_RECENT_SAMPLE``,
``offset = -n``). It gives evenly spaced samples for filtering and the same ~1 ms read
call, but the output is still an on-demand write, so it does not remove the write's
latency.

The e-stop
----------
The e-stop is reported, not raised: each :meth:`_read` updates :attr:`NiDaqRig.estop_active`
from the line, and returns the reading as usual so that the runner can log the sample
that tripped and end the run with a :class:`~hamlab.errors.SafetyTrip` of its own. Once
the e-stop has been seen, :attr:`NiDaqRig.estop_latched` stays true for the life of the
backend and :meth:`_write` writes only the safe 0 V, whatever the caller asks: releasing
the button does not restart the actuator; a new session does. The e-stop must also cut
the driver's power in hardware; the host only observes it (the USB-6221 has no watchdog
that would zero its output if the host died).

The safe state is 0 V on the actuator's driver (the worm gear holds the load). It is
written on configure, on every :meth:`~hamlab.rig.base.Rig.safe`, and by :meth:`_close`
before the tasks are closed: an M-series AO keeps its last value after its task is
cleared, so closing alone would leave the actuator running.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from hamlab.control.signals import M_PB, M_PT, M_ROD, M_THETA, N_SIGNALS
from hamlab.errors import ConfigError, HardwareError
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.rig.base import Rig, RigReading
from hamlab.rig.rigfile import AiChannel, ElbowChannel, PressureChannel, RigFile, RodChannel, load_rig_file

__all__ = ["IO_TIMEOUT_S", "NiDaqRig"]

_log = logging.getLogger(__name__)

#: How long one read or write may take before it is a lost connection (s). Far above a
#: USB round trip, far below a human noticing; the runner's watchdog acts on the error.
IO_TIMEOUT_S = 0.1

_INSTALL_HINT = "the NI-DAQmx backend needs the nidaqmx package: pip install 'hamlab[nidaqmx]'"

#: Where each rig-file input lands in the reading vector.
_SLOT = {"elbow": M_THETA, "rod": M_ROD, "biceps_pressure": M_PB, "triceps_pressure": M_PT}
_SIGNAL = {
    "elbow": "theta_rad",
    "rod": "rod_position_m",
    "biceps_pressure": "biceps_pressure_pa",
    "triceps_pressure": "triceps_pressure_pa",
}


def _import_nidaqmx() -> tuple[Any, Any]:
    """The ``nidaqmx`` module and its constants, or a one-line :class:`HardwareError`."""
    try:
        import nidaqmx
        import nidaqmx.constants
    except ImportError:
        raise HardwareError(_INSTALL_HINT) from None
    return nidaqmx, nidaqmx.constants


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:299] + "…"


class NiDaqRig(Rig):
    """The rig on an NI-DAQmx board (see the module docstring).

    Parameters
    ----------
    rig_file
        The wiring (:func:`hamlab.rig.rigfile.load_rig_file`).
    params
        The physical rig; by default the rig file's ``preset``.

    Raises
    ------
    HardwareError
        ``nidaqmx`` is not installed (one line with the install command).
    ConfigError
        The elbow's AI range cannot hold the joint's range of motion.
    """

    kind = "nidaqmx"

    def __init__(self, rig_file: RigFile, params: RigParams | None = None) -> None:
        self._nidaqmx, self._constants = _import_nidaqmx()
        params = params if params is not None else load_preset(rig_file.preset)
        self.rig_file = rig_file
        wiring = rig_file.nidaqmx
        self._inputs = wiring.analog_inputs()
        super().__init__(
            params,
            plant_kind="twin",
            input_unit="V",
            # The driver's volts, narrowed to what the AO range can express so that the
            # controllers' anti-windup sees the real limits.
            input_limits=rig_file.command_limits_v(params.twin.actuator.supply_voltage_v),
            measured=tuple(_SIGNAL[name] for name, _ in self._inputs),
            rate_hz=rig_file.rate_hz,
        )
        self._check_elbow_range(rig_file, params)
        self._stroke_m = params.twin.actuator.stroke_m
        self._tasks: dict[str, Any] = {}
        self._estop_active_low = wiring.estop is None or wiring.estop.active_low
        #: The e-stop line's state at the last read (False when no e-stop is wired).
        self.estop_active = False
        #: True once the e-stop has been seen; writes are then 0 V until a new session.
        self.estop_latched = False

    @classmethod
    def from_file(cls, path: str | Path) -> NiDaqRig:
        """Load a rig file (a built-in name or a path) and its preset."""
        rf = load_rig_file(path)
        if not isinstance(rf, RigFile):
            raise ConfigError(f"rig file {str(path)!r} is for the {rf.backend!r} backend, not nidaqmx")
        return cls(rf)

    @staticmethod
    def _check_elbow_range(rig_file: RigFile, params: RigParams) -> None:
        elbow = rig_file.nidaqmx.elbow
        # A reading clipped at the AI range's edge would look like a valid angle, and the
        # angle interlock could miss a joint past its limit.
        for angle in (params.joint.angle_min_rad, params.joint.angle_max_rad):
            v = elbow.volts(angle)
            if not elbow.min_v <= v <= elbow.max_v:
                raise ConfigError(
                    f"rig file {rig_file.name!r}: nidaqmx.elbow: the joint limit "
                    f"{math.degrees(angle):.1f} deg reads {v:.3f} V, outside "
                    f"[min_v, max_v] = [{elbow.min_v}, {elbow.max_v}] "
                    "(check mid_v, volts_per_rad and sign)"
                )

    # -- the lifecycle --------------------------------------------------------------
    def _configure(self) -> None:
        try:
            self._create_tasks()
        except BaseException as exc:
            self._close_tasks()
            if isinstance(exc, Exception):
                raise HardwareError(f"nidaqmx: cannot set up the tasks: {_one_line(exc)}") from exc
            raise

    def _create_tasks(self) -> None:
        nidaqmx, constants = self._nidaqmx, self._constants
        wiring = self.rig_file.nidaqmx
        ai = self._tasks["ai"] = nidaqmx.Task()
        for name, ch in self._inputs:
            ai.ai_channels.add_ai_voltage_chan(
                wiring.physical(ch.channel),
                name_to_assign_to_channel=name,
                terminal_config=getattr(constants.TerminalConfiguration, ch.terminal),
                min_val=ch.min_v,
                max_val=ch.max_v,
            )
        ao = self._tasks["ao"] = nidaqmx.Task()
        act = wiring.actuator
        ao.ao_channels.add_ao_voltage_chan(
            wiring.physical(act.channel),
            name_to_assign_to_channel="actuator",
            min_val=act.min_v,
            max_val=act.max_v,
        )
        if wiring.estop is not None:
            di = self._tasks["di"] = nidaqmx.Task()
            di.di_channels.add_di_chan(
                wiring.physical(wiring.estop.line),
                name_to_assign_to_lines="estop",
                line_grouping=constants.LineGrouping.CHAN_PER_LINE,
            )
        # Started once: an unstarted task starts and stops itself on every call.
        for task in self._tasks.values():
            task.start()

    def _read(self) -> RigReading:
        try:
            raw = self._tasks["ai"].read(timeout=IO_TIMEOUT_S)
            line = self._tasks["di"].read(timeout=IO_TIMEOUT_S) if "di" in self._tasks else None
        except Exception as exc:
            raise HardwareError(f"nidaqmx: read failed: {_one_line(exc)}") from exc
        t = time.monotonic()
        volts = np.atleast_1d(np.asarray(raw, dtype=np.float64)).reshape(-1)
        if volts.size != len(self._inputs):
            raise HardwareError(f"nidaqmx: read {volts.size} analog values, expected {len(self._inputs)}")
        values = np.full(N_SIGNALS, np.nan)
        for (name, ch), v in zip(self._inputs, volts, strict=True):
            values[_SLOT[name]] = self._scale(ch, float(v))
        if line is not None:
            self._update_estop(line)
        return RigReading(t, values)

    def _scale(self, ch: AiChannel, v: float) -> float:
        if isinstance(ch, ElbowChannel):
            return ch.angle_rad(v)
        if isinstance(ch, RodChannel):
            return ch.position_m(v, self._stroke_m)
        if isinstance(ch, PressureChannel):
            return ch.pressure_pa(v)
        raise HardwareError(f"nidaqmx: no scaling for channel {ch.channel}")  # the rig file admits none

    def _update_estop(self, line: object) -> None:
        if isinstance(line, list | tuple):
            line = line[0] if line else False
        high = bool(line)
        active = not high if self._estop_active_low else high
        self.estop_active = active
        if active and not self.estop_latched:
            self.estop_latched = True
            # Zero the output now, not at the next write.
            self.safe()

    def _write(self, command: float) -> None:
        if self.estop_latched:
            command = self.safe_command()
        volts = self.rig_file.nidaqmx.actuator.ao_volts(command)
        try:
            self._tasks["ao"].write(volts, timeout=IO_TIMEOUT_S)
        except Exception as exc:
            raise HardwareError(f"nidaqmx: write failed: {_one_line(exc)}") from exc

    def safe_command(self) -> float:
        """0 V on the actuator's driver: the rod stops and the worm gear holds the load."""
        return 0.0

    def _close(self) -> None:
        ao = self._tasks.get("ao")
        if ao is not None:
            try:
                ao.write(self.rig_file.nidaqmx.actuator.ao_volts(self.safe_command()), timeout=IO_TIMEOUT_S)
            except Exception as exc:  # closing must go on: the other tasks still need it
                _log.warning("nidaqmx: could not write the safe 0 V on close: %s", _one_line(exc))
        self._close_tasks()

    def _close_tasks(self) -> None:
        tasks, self._tasks = self._tasks, {}
        for name, task in tasks.items():
            try:
                task.close()
            except Exception as exc:  # close the others regardless
                _log.warning("nidaqmx: could not close the %s task: %s", name, _one_line(exc))

    def describe(self) -> dict[str, object]:
        out = super().describe()
        out["rig_file"] = self.rig_file.wiring_plan(self.params)
        return out
