"""The NI-DAQmx backend: the thesis rig on an NI USB-6221, as LabVIEW drove it.

Up to four DAQmx tasks, created by :meth:`NiDaqRig.configure` from a rig file
(:mod:`hamlab.rig.rigfile`): one analog-input task holding every wired sensor (the
elbow's potentiometer first, then the rod's feedback pot and the two line pressures), one
analog-output task for the actuator driver's command, one digital-input task for the
e-stop line and one digital-output task for the heartbeat line. The tasks are started
once, explicitly, so that a read or a write is one transfer and not an implicit start,
transfer and stop.

How the loop reads, and what it costs
-------------------------------------
The USB-6221 is a USB M-series board: it has no hardware-timed single-point mode (that
needs PCI/PXI M-series), so there is no board clock pacing a one-sample-in, one-sample-out
loop. Each sample is therefore software-timed and on demand: :meth:`_read` takes one
sample of every analog input in a single ``task.read()`` and one of the e-stop line, and
:meth:`_write` is one ``task.write()`` of the AO plus, with a heartbeat wired, one of the
heartbeat line. The host's wall clock (the runner) paces the loop.

Latency, as estimates (not measured here; ``hamlab rig check --backend nidaqmx`` times
your board): one USB round trip is about 0.5-1 ms, so a sample costs about 2-4 ms (AI
read, DI read, AO write, heartbeat write; 1.5-3 ms without the heartbeat), with jitter of
up to about a millisecond more from USB scheduling and the OS. The angle is therefore
0.5-1 ms old when the controller sees it, and the command reaches the output 0.5-1 ms
after it is computed. The default rate, 200 Hz, leaves that in a 5 ms period (the shipped
rig file argues the number); the pre-flight refuses a rate whose 99th-percentile sample
cost is above half the period, so at the upper estimate it refuses 200 Hz with the
heartbeat wired: measure, then choose the rate.

The alternative, not implemented: a clocked, continuous AI buffer (e.g. 10 kHz) read to
its most recent samples each period (``in_stream.relative_to = MOST_RECENT_SAMPLE``,
``offset = -n``). It gives evenly spaced samples for filtering and the same ~1 ms read
call, but the output is still an on-demand write, so it does not remove the write's
latency.

Faults: the e-stop and a lost board
-----------------------------------
Both raise a :class:`~hamlab.errors.RigFault`, the declared way a backend ends a run:

* The e-stop. Each :meth:`_read` updates :attr:`NiDaqRig.estop_active` from the line.
  The read that first sees it active writes the safe 0 V at once and latches
  :attr:`NiDaqRig.estop_latched` for the life of the backend; while the rig is active
  that read, and every later one, raises :class:`~hamlab.errors.EStopPressed`, and
  :meth:`_write` writes only the safe 0 V (and stops the heartbeat), whatever the
  caller asks: releasing the button does not restart the actuator; a new session does.
  Before :meth:`~hamlab.rig.base.Rig.activate` a read reports the line without raising
  (``hamlab rig zero`` may be run with the e-stop pressed), and ``activate()`` refuses
  with :class:`~hamlab.errors.EStopPressed` while it is pressed or latched. The e-stop
  must also cut the driver's power in hardware; the host only observes it, once a read.
* A lost board. A DAQmx error that means the board is gone or no longer answers (a
  transfer aborted or timed out, the device removed or not responding: see
  :data:`LINK_LOST_ERRORS`) raises :class:`~hamlab.errors.LinkLost`; any other failure of
  a read or a write is a :class:`~hamlab.errors.HardwareError`.

The heartbeat and the safe state
--------------------------------
An M-series AO keeps its last value after its task is cleared, and when the host dies:
the USB-6221 has no watchdog of its own. With ``[nidaqmx.heartbeat]`` in the rig file
the host toggles a digital line at every :meth:`_write` (one extra on-demand transfer,
about 0.5-1 ms, a sample), feeding an external retriggerable watchdog relay that holds
the driver's power only while the toggling goes on. Every safe command (a trip, the
e-stop, the session's end) drives the line low and stops it, so the relay drops then
too. :meth:`NiDaqRig.guarantees` says whether the rig has one, and without it that nothing
stops the actuator if the host dies.

The safe state is 0 V on the actuator's driver (the worm gear holds the load) and the
heartbeat low. It is written on configure, on every :meth:`~hamlab.rig.base.Rig.safe`,
and by :meth:`_close` before the tasks are closed, so closing never leaves the actuator
running.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from hamlab.control.signals import M_PB, M_PT, M_ROD, M_THETA, N_SIGNALS
from hamlab.errors import ConfigError, EStopPressed, HardwareError, LinkLost
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.rig.base import Guarantees, Rig, RigReading
from hamlab.rig.rigfile import AiChannel, ElbowChannel, PressureChannel, RigFile, RodChannel, load_rig_file

__all__ = ["IO_TIMEOUT_S", "LINK_LOST_ERRORS", "NiDaqRig"]

_log = logging.getLogger(__name__)

#: How long one read or write may take before it is a lost connection (s). Far above a
#: USB round trip, far below a human noticing; the runner's watchdog acts on the error.
IO_TIMEOUT_S = 0.1

#: The DAQmx errors (names of :class:`nidaqmx.error_codes.DAQmxErrors`) that mean the board
#: is gone or no longer answers: a USB transfer aborted, timed out or failed, the device
#: removed, reset or not responding, an on-demand sample that did not come in time.
LINK_LOST_ERRORS = (
    "DEVICE_REMOVED",
    "DEV_ABSENT_OR_UNAVAILABLE",
    "DEV_CANNOT_BE_ACCESSED",
    "DEVICE_NOT_USABLE_UNTIL_USB_REPLUG",
    "HARDWARE_NOT_RESPONDING",
    "HW_UNEXPECTEDLY_POWERED_OFF_AND_ON",
    "PAL_TRANSFER_ABORTED",
    "PAL_TRANSFER_TIMED_OUT",
    "PAL_TRANSFER_STOPPED",
    "PAL_USB_TRANSACTION_ERROR",
    "PAL_CONNECTION_ABORTED",
    "PAL_CONNECTION_RESET",
    "PAL_BUS_RESET_OCCURRED",
    "OPERATION_TIMED_OUT",
    "SAMPLES_NOT_YET_AVAILABLE",
)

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
        import nidaqmx.errors
    except ImportError:
        raise HardwareError(_INSTALL_HINT) from None
    return nidaqmx, nidaqmx.constants


def _link_lost_codes(nidaqmx: Any) -> frozenset[int]:
    """The error codes of :data:`LINK_LOST_ERRORS` in this nidaqmx (names it lacks are skipped)."""
    errors = nidaqmx.errors.DAQmxErrors
    return frozenset(int(getattr(errors, name).value) for name in LINK_LOST_ERRORS if hasattr(errors, name))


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
        self._link_lost = _link_lost_codes(self._nidaqmx)
        self._estop_active_low = wiring.estop is None or wiring.estop.active_low
        #: The e-stop line's state at the last read (False when no e-stop is wired).
        self.estop_active = False
        #: True once the e-stop has been seen; writes are then 0 V until a new session.
        self.estop_latched = False
        #: The heartbeat line's level at the last write (False: low, the relay dropping).
        self.heartbeat_level = False
        self._stopping = False  # inside safe(): the heartbeat goes low, not on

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
        if wiring.heartbeat is not None:
            do = self._tasks["do"] = nidaqmx.Task()
            do.do_channels.add_do_chan(
                wiring.physical(wiring.heartbeat.line),
                name_to_assign_to_lines="heartbeat",
                line_grouping=constants.LineGrouping.CHAN_PER_LINE,
            )
        # Started once: an unstarted task starts and stops itself on every call.
        for task in self._tasks.values():
            task.start()

    def _activate(self) -> None:
        if "di" in self._tasks:
            try:
                line = self._tasks["di"].read(timeout=IO_TIMEOUT_S)
            except Exception as exc:
                raise self._io_error("e-stop read", exc) from exc
            self._update_estop(line)
        if self.estop_latched:
            raise EStopPressed(self._estop_message("the rig cannot be activated; "))

    def _read(self) -> RigReading:
        try:
            raw = self._tasks["ai"].read(timeout=IO_TIMEOUT_S)
            line = self._tasks["di"].read(timeout=IO_TIMEOUT_S) if "di" in self._tasks else None
        except Exception as exc:
            raise self._io_error("read", exc) from exc
        t = time.monotonic()
        volts = np.atleast_1d(np.asarray(raw, dtype=np.float64)).reshape(-1)
        if volts.size != len(self._inputs):
            raise HardwareError(f"nidaqmx: read {volts.size} analog values, expected {len(self._inputs)}")
        values = np.full(N_SIGNALS, np.nan)
        for (name, ch), v in zip(self._inputs, volts, strict=True):
            values[_SLOT[name]] = self._scale(ch, float(v))
        if line is not None:
            self._update_estop(line)
        if self.estop_latched and self.state == "active":
            raise EStopPressed(self._estop_message())
        return RigReading(t, values)

    def _io_error(self, what: str, exc: Exception) -> HardwareError:
        """:class:`LinkLost` for a DAQmx error that means the board is gone, else a
        :class:`HardwareError`; one line either way."""
        code = getattr(exc, "error_code", None)
        if isinstance(exc, self._nidaqmx.errors.DaqError) and code in self._link_lost:
            name = getattr(getattr(exc, "error_type", None), "name", "")
            return LinkLost(
                f"nidaqmx: {what} failed, the board no longer answers "
                f"(DAQmx error {code} {name}; unplugged, powered off or hung?): {_one_line(exc)}"
            )
        return HardwareError(f"nidaqmx: {what} failed: {_one_line(exc)}")

    def _estop_message(self, refused: str = "") -> str:
        estop = self.rig_file.nidaqmx.estop
        where = "" if estop is None else f" on {self.rig_file.nidaqmx.physical(estop.line)}"
        now = "pressed (or its loop open)" if self.estop_active else "pressed earlier in this session"
        out = (
            f"the safe 0 V could not be written ({self.safe_error})"
            if self.safe_error
            else "the output is at 0 V and stays there until a new session"
        )
        return f"nidaqmx: e-stop{where} {now}: {refused}{out} (releasing it does not restart the actuator)"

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
        stop = self._stopping or self.estop_latched
        if self.estop_latched:
            command = self.safe_command()
        volts = self.rig_file.nidaqmx.actuator.ao_volts(command)
        try:
            self._tasks["ao"].write(volts, timeout=IO_TIMEOUT_S)
        except Exception as exc:
            raise self._io_error("write", exc) from exc
        do = self._tasks.get("do")
        if do is not None:
            # Toggled only after the AO took the command: a failed write stops the beat.
            level = False if stop else not self.heartbeat_level
            try:
                do.write(level, timeout=IO_TIMEOUT_S)
            except Exception as exc:
                raise self._io_error("heartbeat write", exc) from exc
            self.heartbeat_level = level

    def safe(self) -> None:
        """0 V on the driver and the heartbeat low (the relay drops); never raises."""
        with self._lock:
            self._stopping = True
            try:
                super().safe()
            finally:
                self._stopping = False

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
        do = self._tasks.get("do")
        if do is not None:  # a DO line, too, keeps its level after its task is cleared
            try:
                do.write(False, timeout=IO_TIMEOUT_S)
                self.heartbeat_level = False
            except Exception as exc:
                _log.warning("nidaqmx: could not drive the heartbeat low on close: %s", _one_line(exc))
        self._close_tasks()

    def _close_tasks(self) -> None:
        tasks, self._tasks = self._tasks, {}
        for name, task in tasks.items():
            try:
                task.close()
            except Exception as exc:  # close the others regardless
                _log.warning("nidaqmx: could not close the %s task: %s", name, _one_line(exc))

    def guarantees(self) -> Guarantees:
        """What the rig file's wiring promises when the host fails (see the module docstring)."""
        w = self.rig_file.nidaqmx
        hb = w.heartbeat
        if hb is not None:
            host_stall = (
                f"the external watchdog relay on the heartbeat line {w.physical(hb.line)} cuts the "
                f"actuator driver's power {hb.relay_timeout_s * 1e3:g} ms after the host's last "
                "command (the line toggles at every write; the relay's own release time comes on "
                "top); the analog output itself keeps its last value"
            )
            watchdog_s: float | None = hb.relay_timeout_s
        else:
            host_stall = (
                "NOTHING stops the actuator if the host dies: the USB-6221's analog output keeps "
                "its last value and no heartbeat line to an external watchdog relay is wired "
                "(add [nidaqmx.heartbeat] to the rig file)"
            )
            watchdog_s = None
        if w.estop is not None:
            estop = (
                f"observed by the host on {w.physical(w.estop.line)}, once a read: the read that "
                "sees it writes 0 V and ends the run; it must also cut the driver's power in hardware"
            )
        else:
            estop = "not wired to the DAQ: the host cannot see it; it must cut the driver's power in hardware"
        safe_stop = "0 V on the actuator's driver, written by the host (the worm gear holds the load)" + (
            ", and the heartbeat stopped low so that the relay cuts the driver's power"
            if hb is not None
            else ""
        )
        return Guarantees(
            host_stall=host_stall, hardware_watchdog_s=watchdog_s, estop=estop, safe_stop=safe_stop
        )

    def describe(self) -> dict[str, object]:
        out = super().describe()
        out["rig_file"] = self.rig_file.wiring_plan(self.params)
        return out
