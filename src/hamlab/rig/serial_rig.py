"""The microcontroller backend: the rig's board (or its emulator) behind :class:`Rig`.

The host speaks protocol v1 (``firmware/PROTOCOL.md``) through
:class:`~hamlab.rig.serial_link.SerialLink`; the board samples the four sensors, applies
the actuator command and keeps its own watchdog and limits, so the host is never the only
thing between the loop and a moving actuator (STYLE rule 14).

How the lifecycle maps onto the protocol:

* ``configure()``: open the port, send a lone ``0x00`` and HELLO (a new session: the
  board disarms; a protocol version other than the host's is one :class:`HardwareError`),
  then CONFIG: the sample rate (one telemetry frame per sample), the elbow limits of
  ``params.safety`` (±45° about mid) and the rod's stroke (± ``rod_tolerance_m``) in ADC
  counts, full-scale command and the watchdog. The board ACKs once it has sampled
  under the new configuration.
* ``activate()``: ARM (clears faults latched earlier; the board refuses while an
  e-stop, limit switch or out-of-range angle would trip it at once). From here the host
  must send a COMMAND at least every ``watchdog_ms``: the loop's ``write()`` each sample.
* ``read()``: the newest telemetry frame, in SI. While active, a fault latched on the
  board (watchdog, angle or rod limit, e-stop, limit switch, hardware reset), or the board
  no longer armed, raises :class:`~hamlab.errors.DeviceFault` (also a
  :class:`~hamlab.errors.SafetyTrip`) naming the device's reason; no frame within
  ``telemetry_timeout_s`` (three sample periods by default), or a port that fails,
  raises :class:`~hamlab.errors.LinkLost`.
  Before ``activate()`` and after ``deactivate()`` a read returns the values and leaves
  the faults to :attr:`SerialRig.device_faults` (a fault latched in an earlier session
  is not this run's trip; ARM clears it). :attr:`SerialRig.read_wait_s` says how long
  the read waited for the board's next sample (the board's clock paces the reads).
* ``write(volts)``: COMMAND of ``volts / supply_voltage_v`` of full PWM. It also feeds the
  board's command watchdog: a host that stops writing (dead, hung, or a loop that only
  reads) has the output zeroed by the board (:meth:`SerialRig.guarantees` says when).
* ``deactivate()`` / ``close()``: command 0, DISARM, close the port, on every exit path;
  a link that has died on the way out is recorded in :attr:`SerialRig.shutdown_errors`,
  never raised (the board's watchdog has already stopped the actuator).

Example (needs a board or ``hamlab rig emulate``, so not a doctest)::

    with SerialRig("/dev/ttyACM0", load_preset("thesis")) as rig:
        reading = rig.read()
        rig.write(2.0)  # volts
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from hamlab.control.signals import M_PB, M_PT, M_ROD, M_THETA, N_SIGNALS
from hamlab.errors import ConfigError, DeviceFault, HardwareError, LinkLost
from hamlab.params.models import RigParams
from hamlab.rig.base import FloatArray, Guarantees, Rig, RigReading
from hamlab.rig.counts import ADC_MAX_COUNTS, SensorScaling
from hamlab.rig.protocol import (
    BITS_PER_BYTE,
    LINE_BUDGET,
    MAX_TELEMETRY_HZ,
    PROTOCOL_VERSION,
    Q15_FULL,
    SAMPLE_RATES_HZ,
    TELEMETRY_WIRE_BYTES,
    Channel,
    Config,
    Fault,
    HelloReply,
    LinkStats,
    Status,
    Telemetry,
    line_load,
)
from hamlab.rig.serial_link import DEFAULT_BAUD, SerialLink

#: The default loop rate. The line allows up to 1 kHz (a 40-byte telemetry frame per
#: sample at 1 Mbaud is 40 % of it; see ``protocol.line_load``), but the default stays
#: 200 Hz: the host loop is Python, and at 1 kHz against the emulator it missed 21 of 100
#: deadlines and tripped on a loaded 2-core machine (500 Hz held in one run and missed
#: deadlines in another, with the emulator in the same process). Five ms is still 8
#: samples per period of the 25 Hz velocity filter and 4 per actuator time constant
#: (20 ms), and the 50 ms watchdog is 10 samples, so one late host sample never trips it.
#: Pass ``rate_hz=500`` or ``1000`` where the host keeps up.
DEFAULT_RATE_HZ = 200
#: Telemetry periods ``read()`` waits for a frame before the link counts as lost.
TELEMETRY_TIMEOUT_PERIODS = 3

_FAULT_REASONS = {
    Fault.WATCHDOG: "no command within the watchdog ({watchdog_ms} ms)",
    Fault.ANGLE_LOW: "elbow angle below its limit",
    Fault.ANGLE_HIGH: "elbow angle above its limit",
    Fault.ROD_LOW: "rod position below its limit",
    Fault.ROD_HIGH: "rod position above its limit",
    Fault.ESTOP: "e-stop input open",
    Fault.LIMIT_SWITCH: "limit switch input open",
    Fault.HW_RESET: "the board's hardware watchdog reset the firmware",
}


def fault_names(faults: int) -> tuple[str, ...]:
    """The names of the fault bits set in ``faults``, in bit order.

    >>> fault_names(int(Fault.WATCHDOG | Fault.ESTOP))
    ('WATCHDOG', 'ESTOP')
    """
    return tuple(str(f.name) for f in Fault if faults & f)


def _wrap_diff(now: int, base: int) -> int:
    return (now - base) & 0xFFFF


class SerialRig(Rig):
    """The rig through its microcontroller over a serial port (see the module docstring).

    Parameters
    ----------
    port
        The board's serial port (``/dev/ttyACM0``) or the emulator's pty.
    params
        The rig preset: sensor scaling, actuator supply and stroke, safety limits.
    rate_hz
        Sample and telemetry rate: one of the board's rates (divides 1000, up to 1000 Hz)
        whose telemetry fits the line budget at ``baudrate`` (80 % of the line).
    watchdog_ms
        The board's command watchdog (5..1000 ms).
    baudrate
        The port's baud rate (the firmware runs at 1,000,000; a pty ignores it).
    telemetry_timeout_s
        How long ``read()`` waits for a frame (default: three sample periods).
    reply_timeout_s
        How long a request (HELLO, CONFIG, ARM) waits for its ACK.
    """

    kind = "serial"

    def __init__(
        self,
        port: str,
        params: RigParams,
        *,
        rate_hz: int = DEFAULT_RATE_HZ,
        watchdog_ms: int = 50,
        baudrate: int = DEFAULT_BAUD,
        telemetry_timeout_s: float | None = None,
        reply_timeout_s: float = 0.5,
    ) -> None:
        actuator = params.twin.actuator
        if actuator.input_mode != "voltage":
            raise ConfigError(
                f"twin.actuator.input_mode = {actuator.input_mode!r}: the serial rig's board drives "
                "the actuator with PWM, so it must be 'voltage'"
            )
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, int) or rate_hz not in SAMPLE_RATES_HZ:
            raise ConfigError(f"serial rig rate_hz = {rate_hz!r} must be an integer dividing 1000, >= 10")
        if rate_hz > MAX_TELEMETRY_HZ:  # pragma: no cover - every protocol rate is <= 1000
            raise ConfigError(f"serial rig rate_hz = {rate_hz} must be at most {MAX_TELEMETRY_HZ}")
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise ConfigError(f"serial rig baudrate = {baudrate!r} must be a positive integer")
        load = line_load(rate_hz, baudrate)
        if load > LINE_BUDGET:
            need = rate_hz * TELEMETRY_WIRE_BYTES
            raise ConfigError(
                f"serial rig rate_hz = {rate_hz} at {baudrate} baud: one {TELEMETRY_WIRE_BYTES}-byte "
                f"telemetry frame per sample is {need} B/s, {load:.0%} of the line's "
                f"{baudrate // BITS_PER_BYTE} B/s (at most {LINE_BUDGET:.0%}); lower the rate or "
                f"raise the baud (the firmware runs at {DEFAULT_BAUD})"
            )
        supply = actuator.supply_voltage_v
        super().__init__(
            params,
            plant_kind="twin",
            input_unit="V",
            input_limits=(-supply, supply),
            measured=("theta_rad", "rod_position_m", "biceps_pressure_pa", "triceps_pressure_pa"),
            rate_hz=rate_hz,
        )
        self.port = port
        self.baudrate = baudrate
        self.supply_voltage_v = supply
        self.scaling = SensorScaling.from_params(params)
        self.config = self._config(rate_hz, watchdog_ms)
        period = self.config.sample_period_s
        self.telemetry_timeout_s = (
            TELEMETRY_TIMEOUT_PERIODS * period if telemetry_timeout_s is None else float(telemetry_timeout_s)
        )
        if not self.telemetry_timeout_s > 0:
            raise ConfigError(f"serial rig telemetry_timeout_s = {telemetry_timeout_s!r} must be > 0")
        self.reply_timeout_s = reply_timeout_s
        self.link: SerialLink | None = None
        #: The board's HELLO reply (versions, board type), after configure().
        self.device: HelloReply | None = None
        #: The newest telemetry frame read.
        self.last_telemetry: Telemetry | None = None
        #: What failed on the way out (a dead link): recorded, never raised.
        self.shutdown_errors: list[str] = []
        self._host_stats: LinkStats | None = None
        self._base: Telemetry | None = None  # device counters at configure (they wrap at 2**16)
        self._frames = 0
        self._skipped = 0
        #: How long the last read() waited for the board's next sample (s): time paced by
        #: the board's clock, not spent working (the pre-flight's rate check leaves it out).
        self.read_wait_s = 0.0

    def _config(self, rate_hz: int, watchdog_ms: int) -> Config:
        """The board's configuration: ``params.safety`` limits in ADC counts.

        An angle limit becomes the last count inside it (the board trips on a count
        strictly outside). The rod's limits are its stroke widened by ``rod_tolerance_m``;
        with a potentiometer spanning exactly the stroke these are the ADC's rails.
        """
        s, safety = self.scaling, self.params.safety
        stroke = self.params.twin.actuator.stroke_m

        def counts(c: float, rnd: Callable[[float], int]) -> int:
            return int(min(max(rnd(c), 0), ADC_MAX_COUNTS))

        return Config(
            sample_rate_hz=rate_hz,
            channel_mask=0x0F,
            telemetry_divider=1,
            angle_min_counts=counts(s.angle_counts(safety.angle_min_rad), math.ceil),
            angle_max_counts=counts(s.angle_counts(safety.angle_max_rad), math.floor),
            rod_min_counts=counts(s.rod_counts(-safety.rod_tolerance_m), math.ceil),
            rod_max_counts=counts(s.rod_counts(stroke + safety.rod_tolerance_m), math.floor),
            max_command=Q15_FULL,
            watchdog_ms=watchdog_ms,
        )

    # -- the lifecycle hooks -----------------------------------------------------------
    def _configure(self) -> None:
        link = SerialLink.open(self.port, baudrate=self.baudrate, reply_timeout_s=self.reply_timeout_s)
        self.link = link
        self._host_stats = link.stats
        try:
            try:
                self.device = link.hello()
            except HardwareError as exc:
                raise HardwareError(
                    f"serial rig on {self.port}: {exc} (flash the firmware of this hamlab: firmware/)"
                    if "version" in str(exc)
                    else f"serial rig on {self.port}: {exc}"
                ) from None
            if (
                self.device.n_channels < len(Channel)
                or self.device.max_sample_rate_hz < self.config.sample_rate_hz
            ):
                raise HardwareError(
                    f"serial rig on {self.port}: the board has {self.device.n_channels} channels and "
                    f"samples at most {self.device.max_sample_rate_hz} Hz; need {len(Channel)} at "
                    f"{self.config.sample_rate_hz} Hz"
                )
            link.configure(self.config)
            first = link.latest_telemetry(self.reply_timeout_s)
            if first is None:
                raise HardwareError(f"serial rig on {self.port}: no telemetry after CONFIG")
            self._base = self.last_telemetry = first
        except BaseException:
            self.link = None
            link.close()
            raise

    def _activate(self) -> None:
        link = self._require_link()
        # Decode what queued up while the host was busy between configure() and now (a
        # second at 500 Hz is 500 frames, ~30 ms of decoding): the board's watchdog runs
        # from the ARM, and decoding that backlog after it would starve it.
        for _ in range(1000):  # bounded: 4 MB, however fast the board streams
            if not link.poll(0.0):
                break
        link.telemetry.clear()
        link.arm()
        # Frames sampled before the ARM may carry the faults it cleared: start afresh.
        link.telemetry.clear()
        link.faults.clear()
        # The watchdog runs from the ARM: a first command now gives the loop a full period.
        link.command(0.0)
        t = link.read_telemetry(max(self.telemetry_timeout_s, self.reply_timeout_s))
        if t is None:
            raise HardwareError(f"serial rig on {self.port}: no telemetry after ARM")
        self.last_telemetry = t

    def _read(self) -> RigReading:
        link = self._require_link()
        link.poll(0.0)
        queued = bool(link.telemetry)
        t_wait = time.monotonic()
        t = link.read_telemetry(self.telemetry_timeout_s)
        self.read_wait_s = 0.0 if queued else time.monotonic() - t_wait
        if t is None:
            raise LinkLost(
                f"serial rig on {self.port}: no telemetry for {self.telemetry_timeout_s * 1e3:.0f} ms "
                "(board unplugged, reset or hung?)"
            )
        while link.telemetry:  # the loop wants the newest sample; count the ones it missed
            t = link.telemetry.popleft()
            self._skipped += 1
        self._frames += 1
        self.last_telemetry = t
        now = time.monotonic()
        if self.state == "active":
            if t.faults:
                raise DeviceFault(f"serial rig: the board tripped: {self._describe_faults(t.faults)}")
            if not t.status & Status.ARMED:
                raise DeviceFault("serial rig: the board is no longer armed (reset or another host's HELLO?)")
        return RigReading(now, self._to_si(t))

    def _write(self, command: float) -> None:
        self._require_link().command(command / self.supply_voltage_v)

    def _deactivate(self) -> None:
        link = self.link
        if link is None:
            return
        try:
            link.command(0.0)
            link.disarm()
            # Leave only once a sample taken after the DISARM shows the output at zero.
            deadline = time.monotonic() + max(0.1, 4 * self.config.sample_period_s)
            while True:
                t = link.read_telemetry(max(0.0, deadline - time.monotonic()))
                if t is None:
                    self.shutdown_errors.append("disarm: no telemetry confirmed the output at zero")
                    return
                self.last_telemetry = t
                if t.output == 0 and not t.status & Status.ARMED:
                    return
        except (HardwareError, OSError) as exc:
            self.shutdown_errors.append(f"disarm: {exc}")

    def _close(self) -> None:
        link, self.link = self.link, None
        if link is None:
            return
        try:
            link.close()
        except Exception as exc:  # the port may have vanished; the board is already disarmed or tripped
            self.shutdown_errors.append(f"close: {exc}")

    def safe_command(self) -> float:
        """0 V: the worm gear holds the load where it is."""
        return 0.0

    def guarantees(self) -> Guarantees:
        """The board's own watchdog and switch inputs (firmware/PROTOCOL.md, "Safety
        behaviour"): the firmware trips, zeroing the output in that sample, when no
        command has arrived for ``watchdog_ms``, so the output is zero at most
        ``watchdog_ms`` plus one sample period after the last command arrived."""
        c = self.config
        period_s = c.sample_period_s
        return Guarantees(
            host_stall=(
                f"the board's command watchdog (firmware) zeroes the output and disarms when no "
                f"command has arrived for {c.watchdog_ms} ms: at most {c.watchdog_ms} ms + one "
                f"{period_s * 1e3:g} ms sample after the last one; the AVR's hardware watchdog "
                "(~60 ms) resets a hung firmware, which boots with the output off"
            ),
            hardware_watchdog_s=round(c.watchdog_ms / 1e3 + period_s, 9),  # 0.055, not 0.055000000000000004
            estop=(
                "wired to the board: the firmware zeroes the output and disarms in the sample it "
                "opens, without the host, and latches ESTOP (the host ends the run on a DeviceFault)"
            ),
            safe_stop=(
                "0 V commanded by the host, then DISARM; every board trip (watchdog, angle or rod "
                "limit, e-stop, limit switch) zeroes the output in firmware"
            ),
        )

    def __enter__(self) -> SerialRig:  # typed as this class, so `as rig` sees link_stats
        super().__enter__()
        return self

    # -- what the runner reads -----------------------------------------------------------
    @property
    def device_faults(self) -> tuple[str, ...]:
        """The faults latched on the board at the last telemetry frame (names, bit order)."""
        return () if self.last_telemetry is None else fault_names(int(self.last_telemetry.faults))

    @property
    def link_stats(self) -> dict[str, int]:
        """Link health for the run's stop document: the host's counts of bad and missing
        device frames, the board's of host frames (since configure), and the frames read and
        skipped (older than the newest when ``read()`` came)."""
        out: dict[str, int] = {"telemetry_read": self._frames, "telemetry_skipped": self._skipped}
        stats = self._host_stats
        if stats is not None:
            out.update(
                host_frames=stats.frames,
                host_crc_errors=stats.crc_errors,
                host_framing_errors=stats.framing_errors,
                host_version_errors=stats.version_errors,
                host_frames_lost=stats.lost,
                host_frames_reordered=stats.reordered,
                host_resyncs=stats.resyncs,
            )
        t, b = self.last_telemetry, self._base
        if t is not None and b is not None:
            for name in (
                "crc_errors",
                "framing_errors",
                "frames_lost",
                "frames_reordered",
                "overruns",
                "tx_dropped",
            ):
                out[f"device_{name}"] = _wrap_diff(getattr(t, name), getattr(b, name))
        return out

    def describe(self) -> dict[str, object]:
        d = super().describe()
        c = self.config
        d.update(
            port=self.port,
            protocol_version=PROTOCOL_VERSION,
            watchdog_ms=c.watchdog_ms,
            telemetry_timeout_s=self.telemetry_timeout_s,
            config={
                "sample_rate_hz": c.sample_rate_hz,
                "angle_counts": [c.angle_min_counts, c.angle_max_counts],
                "rod_counts": [c.rod_min_counts, c.rod_max_counts],
                "max_command_q15": c.max_command,
            },
        )
        if self.device is not None:
            d.update(
                firmware_version=".".join(map(str, self.device.firmware_version)),
                board=self.device.board,
            )
        return d

    # -- helpers -------------------------------------------------------------------------
    def _require_link(self) -> SerialLink:
        if self.link is None:
            raise HardwareError(f"serial rig on {self.port}: the link is not open")
        return self.link

    def _describe_faults(self, faults: int) -> str:
        parts = [
            f"{f.name} ({_FAULT_REASONS[f].format(watchdog_ms=self.config.watchdog_ms)})"
            for f in Fault
            if faults & f
        ]
        return ", ".join(parts)

    def _to_si(self, t: Telemetry) -> FloatArray:
        s = self.scaling
        v = np.full(N_SIGNALS, np.nan)
        v[M_THETA] = s.counts_to_angle_rad(t.adc[Channel.ELBOW])
        v[M_ROD] = s.counts_to_rod_m(t.adc[Channel.ROD])
        v[M_PB] = s.counts_to_pressure_pa(t.adc[Channel.PRESSURE_BICEPS])
        v[M_PT] = s.counts_to_pressure_pa(t.adc[Channel.PRESSURE_TRICEPS])
        return v
