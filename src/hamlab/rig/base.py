"""The one interface every rig backend has: simulated, NI-DAQmx, microcontroller.

The lifecycle follows ros2_control's hardware interface::

    unconfigured --configure()--> inactive --activate()--> active
    active --deactivate()--> inactive --close()--> finalized

* :meth:`Rig.configure` opens the hardware (creates DAQ channels, opens the port) and
  writes the safe command; nothing moves yet.
* :meth:`Rig.activate` enables the output (arms the board); from here :meth:`Rig.write`
  drives the actuator.
* :meth:`Rig.read` returns a timestamped reading: the sensors' values in the loop's
  layout (:data:`hamlab.control.signals.SIGNAL_NAMES`, SI, NaN where a signal is not
  measured) and the monotonic time it was taken.
* :meth:`Rig.safe` writes the safe command. It never raises (a failing backend is
  already as safe as it can be made from the host) and may be called from any thread,
  any number of times. :meth:`Rig.deactivate` is ``safe()`` then disable.

As a context manager a rig is configured and activated on entry, and deactivated and
closed on *every* exit: normal end, exception, KeyboardInterrupt. The runner adds signals
and a watchdog (:mod:`hamlab.rig.runner`).
"""

from __future__ import annotations

import abc
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from hamlab.errors import HardwareError
from hamlab.params.models import RigParams

FloatArray = npt.NDArray[np.float64]
RigState = Literal["unconfigured", "inactive", "active", "finalized"]


@dataclass(frozen=True)
class Guarantees:
    """What a backend can and cannot promise when the host fails (said at every run's
    start, recorded in its ``events.jsonl``).

    Each field is one sentence in the operator's words.
    """

    #: What stops the actuator if the host stalls or dies (a board's watchdog, an external
    #: relay on a heartbeat line, or nothing).
    host_stall: str
    #: The time from the host's last command to the output being made safe without the
    #: host (s), or None when nothing but the host can make it safe.
    hardware_watchdog_s: float | None
    #: How an e-stop input acts (in hardware, observed by the host, or not wired).
    estop: str
    #: Where the safe stop runs and what it is (the plant's stop category).
    safe_stop: str

    def lines(self) -> list[str]:
        return [
            f"if the host stalls: {self.host_stall}",
            f"e-stop: {self.estop}",
            f"safe stop: {self.safe_stop}",
        ]

    def to_dict(self) -> dict[str, object]:
        return {
            "host_stall": self.host_stall,
            "hardware_watchdog_s": self.hardware_watchdog_s,
            "estop": self.estop,
            "safe_stop": self.safe_stop,
        }


class RigReading(NamedTuple):
    """A reading and the monotonic time (s) at which it was taken."""

    t_s: float
    values: FloatArray


class Rig(abc.ABC):
    """Base class of every backend (see the module docstring for the contract)."""

    #: Backend name ("sim", "nidaqmx", "serial").
    kind: str = "rig"

    def __init__(
        self,
        params: RigParams,
        *,
        plant_kind: str,
        input_unit: str,
        input_limits: tuple[float, float],
        measured: tuple[str, ...],
        rate_hz: float,
    ) -> None:
        self.params = params
        #: Which model the rig is ("twin": the actuator's voltage drives it; "thesis": U).
        self.plant_kind = plant_kind
        self.input_unit = input_unit
        self.input_limits = input_limits
        self.measured = measured
        #: The loop rate the backend runs at by default.
        self.rate_hz = float(rate_hz)
        self.state: RigState = "unconfigured"
        self._lock = threading.RLock()
        self.last_command = float("nan")
        #: Why the last :meth:`safe` could not write, or "".
        self.safe_error = ""

    # -- what a backend implements --------------------------------------------------
    @abc.abstractmethod
    def _configure(self) -> None: ...

    @abc.abstractmethod
    def _read(self) -> RigReading: ...

    @abc.abstractmethod
    def _write(self, command: float) -> None: ...

    def _activate(self) -> None:  # noqa: B027 (optional hook)
        """Enable the output (default: nothing beyond the first write)."""

    def _deactivate(self) -> None:  # noqa: B027 (optional hook)
        """Disable the output after the safe command (default: nothing)."""

    def _close(self) -> None:  # noqa: B027 (optional hook)
        """Release the hardware (default: nothing)."""

    def mark_start(self) -> None:  # noqa: B027 (optional hook)
        """The run's first sample is about to be taken (the simulated rig times its faults
        from here)."""

    @classmethod  # noqa: B027 (optional hook)
    def prepare_process(cls) -> None:
        """Warm, in a fresh process, what this backend's first rig there will need (the
        panel's loop process calls it while it waits for a run; default: nothing)."""

    def record_truth(self, directory: str | Path) -> Path | None:
        """Record the plant's true state beside the run's record, where the backend knows it
        (the simulated rig's board writes ``truth.csv``); the file, or None (hardware: the
        truth is what the sensors say)."""
        return None

    def guarantees(self) -> Guarantees:
        """What this backend promises when the host fails (override per backend)."""
        return Guarantees(
            host_stall="nothing outside the host: the output keeps its last value",
            hardware_watchdog_s=None,
            estop="not wired",
            safe_stop="run by the host only",
        )

    def safe_command(self) -> float:
        """The command :meth:`safe` writes (the preset's safe state; 0 V by default)."""
        lo, hi = self.input_limits
        return float(min(max(0.0, lo), hi))

    # -- the lifecycle --------------------------------------------------------------
    def configure(self) -> None:
        if self.state != "unconfigured":
            raise HardwareError(f"{self.kind} rig: configure() in state {self.state!r}")
        self._configure()
        self.state = "inactive"
        self.safe()

    def activate(self) -> None:
        if self.state != "inactive":
            raise HardwareError(f"{self.kind} rig: activate() in state {self.state!r} (configure first)")
        self._activate()
        self.state = "active"

    def read(self) -> RigReading:
        if self.state not in ("inactive", "active"):
            raise HardwareError(f"{self.kind} rig: read() in state {self.state!r}")
        return self._read()

    def write(self, command: float) -> None:
        if self.state != "active":
            raise HardwareError(f"{self.kind} rig: write() in state {self.state!r} (activate first)")
        lo, hi = self.input_limits
        value = float(min(max(float(command), lo), hi)) if np.isfinite(command) else self.safe_command()
        with self._lock:
            self._write(value)
            self.last_command = value

    def safe(self) -> None:
        """Write the safe command; never raises."""
        if self.state in ("unconfigured", "finalized"):
            return
        # The safe path must not raise: a backend failing here is as safe as the host can make
        # it (a microcontroller's own watchdog then stops the actuator); the failure is kept.
        try:
            with self._lock:
                value = self.safe_command()
                self._write(value)
                self.last_command = value
                self.safe_error = ""
        except Exception as exc:
            self.safe_error = f"{type(exc).__name__}: {exc}"

    def deactivate(self) -> None:
        if self.state != "active":
            return
        self.safe()
        try:
            self._deactivate()
        finally:
            self.state = "inactive"

    def close(self) -> None:
        if self.state == "finalized":
            return
        try:
            self.deactivate()
            self.safe()
        finally:
            try:
                self._close()
            finally:
                self.state = "finalized"

    def __enter__(self) -> Rig:
        try:
            self.configure()
            self.activate()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> dict[str, object]:
        """What a run's start document records about the backend."""
        return {
            "backend": self.kind,
            "plant": self.plant_kind,
            "input_unit": self.input_unit,
            "input_limits": list(self.input_limits),
            "measured": list(self.measured),
            "rate_hz": self.rate_hz,
        }
