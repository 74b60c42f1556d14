"""A device emulator: the firmware's C core on a simulated rig, behind a pseudo-terminal.

The same core that runs on the ATmega328P (:mod:`hamlab.rig.native`) gets a Python
hardware layer: its ADC reads the :class:`~hamlab.plant.TwinPlant` (angle, rod, line
pressures through :class:`~hamlab.rig.counts.SensorScaling`), its PWM output becomes
the actuator voltage, and its serial port is a pty, so a host client opens the printed
path exactly as it opens the board's USB serial port. The plant advances in real time,
by the wall-clock time between samples.

Example (real time, so not a doctest)::

    with Emulator() as emu:
        print(emu.port)  # /dev/pts/N: open it with SerialLink.open()
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hamlab.errors import HardwareError
from hamlab.params.models import RigParams
from hamlab.params.presets import load_preset
from hamlab.plant import TwinPlant
from hamlab.rig.counts import SensorScaling
from hamlab.rig.native import NativeCore
from hamlab.rig.protocol import Q15_FULL, Board

IN_ESTOP = 1 << 0
IN_LIMIT_SWITCH = 1 << 1
#: The longest real-time step the plant takes at once (a stalled host thread must not
#: make the plant jump, nor the core count a sample as on time).
MAX_STEP_S = 0.05


@dataclass(frozen=True)
class EmulatorSnapshot:
    """The simulated rig at the last sample (for tests and displays; SI units)."""

    time_s: float
    state: npt.NDArray[np.float64]  # TwinPlant state
    voltage_v: float
    output_q15: int
    adc: tuple[int, int, int, int]
    samples: int
    status: int = 0  # the core's status bits after this sample (ARMED, ...)
    faults: int = 0  # the core's latched fault bits


class Emulator:
    """Run the firmware core against a :class:`TwinPlant` over a pty.

    ``start()`` opens the pty and a thread; ``port`` is the path to open; ``stop()`` (or
    leaving the ``with`` block) ends it. ``estop`` and ``limit_switch`` set the switch
    inputs, as a test bench would. ``history`` keeps the last ``history`` samples'
    snapshots (device time, output, status), so a test can see what the board did
    between two looks.
    """

    def __init__(
        self,
        params: RigParams | None = None,
        *,
        scaling: SensorScaling | None = None,
        history: int = 0,
    ) -> None:
        self.params = params if params is not None else load_preset("thesis")
        self.scaling = scaling if scaling is not None else SensorScaling.from_params(self.params)
        self.plant = TwinPlant(self.params)
        self.plant.reset()
        self.plant.step(0.0, 1e-3)  # compile the plant's kernels before real time starts
        self.plant.reset()
        self.supply_v = self.params.twin.actuator.supply_voltage_v
        self.estop = False
        self.limit_switch = False
        self.tx_dropped = 0
        self._core: NativeCore | None = None
        self._master = -1
        self._slave = -1
        self._port = ""
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._error: BaseException | None = None
        self._snapshot = EmulatorSnapshot(0.0, self.plant.reset(), 0.0, 0, (0, 0, 0, 0), 0)
        self._history: deque[EmulatorSnapshot] = deque(maxlen=max(1, history))
        self._keep_history = history > 0

    # -- lifecycle -----------------------------------------------------------------
    def start(self) -> str:
        """Open the pty, start the device thread, return the port path."""
        if self._thread is not None:
            return self._port
        self._core = NativeCore(Board.EMULATOR)
        self._master, self._slave = os.openpty()
        # Raw: no echo, no newline translation, no flow-control bytes swallowed.
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self._port = os.ttyname(self._slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="hamlab-emulator", daemon=True)
        self._thread.start()
        return self._port

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1

    close = stop

    def __enter__(self) -> Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> str:
        if not self._port:
            raise HardwareError("emulator not started: call start() first")
        return self._port

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> EmulatorSnapshot:
        """The rig at the last sample; re-raises an error that ended the device thread."""
        if self._error is not None:
            raise HardwareError(f"emulator thread failed: {self._error}") from self._error
        with self._lock:
            return self._snapshot

    def history(self) -> list[EmulatorSnapshot]:
        """The last samples' snapshots, oldest first (empty unless ``history`` was set)."""
        with self._lock:
            return list(self._history) if self._keep_history else []

    # -- the device ------------------------------------------------------------------
    def _adc(self, x: npt.NDArray[np.float64]) -> tuple[int, int, int, int]:
        s = self.scaling
        return (
            round(s.angle_counts(float(x[0]))),
            round(s.rod_counts(float(x[2]))),
            round(s.pressure_counts(float(x[4]))),
            round(s.pressure_counts(float(x[5]))),
        )

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # reported through snapshot(); the thread must end safe
            self._error = exc

    def _loop(self) -> None:
        core = self._core
        if core is None:
            raise HardwareError("emulator core missing: start() creates it")
        t0 = time.monotonic()
        last = t0
        next_tick = t0
        voltage = 0.0
        x = self.plant.reset()
        samples = 0
        pending = b""
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, next_tick - now)
            ready, _, _ = select.select([self._master], [], [], min(timeout, 0.01))
            now = time.monotonic()
            now_us = int((now - t0) * 1e6)
            if ready:
                try:
                    data = os.read(self._master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:  # EIO: no client has the port open (we hold the slave)
                    data = b""
                core.rx(data, now_us)
            if now >= next_tick:
                dt = min(now - last, MAX_STEP_S)
                if dt > 0:
                    x = self.plant.step(voltage, dt)
                last = now
                adc = self._adc(x)
                inputs = (IN_ESTOP if self.estop else 0) | (IN_LIMIT_SWITCH if self.limit_switch else 0)
                out = core.tick(now_us, adc, inputs)
                voltage = out / Q15_FULL * self.supply_v
                samples += 1
                snap = EmulatorSnapshot(now - t0, x, voltage, out, adc, samples, core.status, core.faults)
                with self._lock:
                    self._snapshot = snap
                    if self._keep_history:
                        self._history.append(snap)
                period = core.period_us / 1e6
                next_tick += period
                if next_tick < now - 5 * period:  # far behind (debugger, suspended): re-anchor
                    next_tick = now + period
            pending += core.take_tx()
            if pending:
                try:
                    n = os.write(self._master, pending)
                    pending = pending[n:]
                except BlockingIOError:
                    pass
                if len(pending) > 4096:  # nobody reads: drop the oldest, as a full UART would
                    self.tx_dropped += len(pending)
                    pending = b""
