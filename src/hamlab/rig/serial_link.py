"""A host client of the rig microcontroller (or its emulator) over a serial port.

Single-threaded and synchronous: requests (hello, configure, arm) wait for their ACK or
NACK while telemetry keeps arriving and is queued; a control loop calls
:meth:`SerialLink.command` and :meth:`SerialLink.read_telemetry` once per sample. On
every exit from a ``with`` block the device is disarmed (and, should the host die
instead, the device's own 50 ms watchdog stops the actuator).

Real ports are opened with pyserial (``pip install hamlab[serial]``); any object with
``read(size, timeout_s)``, ``write`` and ``close`` (:class:`ByteStream`) works too.

Example (needs a board or ``hamlab rig emulate``, so not a doctest)::

    with SerialLink.open("/dev/ttyACM0") as link:
        link.hello()
        link.configure(Config(sample_rate_hz=200, watchdog_ms=50))
        link.arm()
        link.command(0.2)
        telemetry = link.read_telemetry(timeout_s=0.1)
"""

from __future__ import annotations

import importlib
import time
from collections import deque
from typing import Any, Protocol

from hamlab.errors import ConfigError, HardwareError, LinkLost
from hamlab.rig.protocol import (
    LINK_BAUD,
    PROTOCOL_VERSION,
    Ack,
    Arm,
    Command,
    Config,
    FaultReport,
    Hello,
    HelloReply,
    LinkStats,
    Message,
    MsgType,
    Nack,
    NackReason,
    StreamDecoder,
    Telemetry,
    encode,
)

#: The firmware's line rate (a pty ignores it).
DEFAULT_BAUD = LINK_BAUD


class ByteStream(Protocol):
    """The transport a :class:`SerialLink` needs."""

    def read(self, size: int, timeout_s: float) -> bytes:
        """Up to ``size`` bytes, waiting at most ``timeout_s`` for the first."""
        ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class PySerialStream:
    """A :class:`ByteStream` over a pyserial port."""

    def __init__(self, port: str, baudrate: int = DEFAULT_BAUD) -> None:
        try:
            serial: Any = importlib.import_module("serial")
        except ImportError:
            raise HardwareError(
                "opening a serial port needs pyserial: pip install 'hamlab[serial]'"
            ) from None
        try:
            self._port = serial.Serial(port, baudrate=baudrate, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"serial port {port!r} could not be opened: {exc}") from None
        self._port.reset_input_buffer()

    def read(self, size: int, timeout_s: float) -> bytes:
        self._port.timeout = max(0.0, timeout_s)
        first: bytes = self._port.read(1)
        if not first:
            return b""
        self._port.timeout = 0
        rest: bytes = self._port.read(max(0, size - 1))
        return first + rest

    def write(self, data: bytes) -> None:
        self._port.write(data)

    def close(self) -> None:
        self._port.close()


class SerialLink:
    """Protocol-level client: sequence numbers, request/response, queued telemetry."""

    def __init__(self, stream: ByteStream, *, reply_timeout_s: float = 0.5, max_queued: int = 4096) -> None:
        self.stream = stream
        self.reply_timeout_s = reply_timeout_s
        self.decoder = StreamDecoder()
        self.telemetry: deque[Telemetry] = deque(maxlen=max_queued)
        self.faults: deque[FaultReport] = deque(maxlen=256)
        self.device: HelloReply | None = None
        self.config: Config | None = None
        self._replies: deque[Ack | Nack | HelloReply] = deque(maxlen=64)
        self._seq = 0
        self._closed = False

    @classmethod
    def open(cls, port: str, *, baudrate: int = DEFAULT_BAUD, reply_timeout_s: float = 0.5) -> SerialLink:
        """Open a serial port (a board's USB port or the emulator's pty) with pyserial."""
        return cls(PySerialStream(port, baudrate), reply_timeout_s=reply_timeout_s)

    # -- lifecycle -------------------------------------------------------------------
    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disarm (best effort: the device's watchdog covers a dead link) and close."""
        if self._closed:
            return
        self._closed = True
        try:
            self.send(Arm(arm=False))
        except (OSError, HardwareError):
            pass
        finally:
            self.stream.close()

    @property
    def stats(self) -> LinkStats:
        """Host-side counts of CRC errors, framing errors, lost and reordered device frames."""
        return self.decoder.stats

    # -- sending and receiving -------------------------------------------------------------
    def send(self, msg: Message, *, version: int = PROTOCOL_VERSION) -> int:
        """Send one message; return its sequence number."""
        seq = self._seq
        self._seq = (self._seq + 1) & 0xFFFF
        try:
            self.stream.write(encode(msg, seq, version=version))
        except OSError as exc:  # pyserial's SerialException is one: a pulled cable, a dead port
            raise LinkLost(f"serial write failed: {exc}") from None
        return seq

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read what has arrived (waiting up to ``timeout_s`` for the first byte) and sort
        it into the queues; return the number of messages."""
        try:
            data = self.stream.read(4096, timeout_s)
        except OSError as exc:
            raise LinkLost(f"serial read failed: {exc}") from None
        packets = self.decoder.feed(data)
        for p in packets:
            m = p.message
            if isinstance(m, Telemetry):
                self.telemetry.append(m)
            elif isinstance(m, FaultReport):
                self.faults.append(m)
            elif isinstance(m, Ack | Nack | HelloReply):
                self._replies.append(m)
        return len(packets)

    def _await_reply(self, msg_type: MsgType, seq: int, version: int = PROTOCOL_VERSION) -> Ack | HelloReply:
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            while self._replies:
                r = self._replies.popleft()
                if isinstance(r, Nack) and r.type == msg_type and r.seq == seq:
                    if r.reason == NackReason.BAD_VALUE:
                        raise ConfigError(r.describe(version))
                    raise HardwareError(r.describe(version))
                if isinstance(r, Ack) and r.type == msg_type and r.seq == seq:
                    return r
                if isinstance(r, HelloReply) and msg_type is MsgType.HELLO:
                    return r
            left = deadline - time.monotonic()
            if left <= 0:
                raise HardwareError(
                    f"no reply to {msg_type.name} (seq {seq}) within {self.reply_timeout_s:g} s: "
                    "is the device connected and running hamlab firmware?"
                )
            self.poll(min(left, 0.05))

    def request(self, msg: Message, *, version: int = PROTOCOL_VERSION) -> Ack | HelloReply:
        """Send a request and wait for its ACK (or the HELLO reply); a NACK raises."""
        seq = self.send(msg, version=version)
        msg_type = {Hello: MsgType.HELLO, Config: MsgType.CONFIG, Arm: MsgType.ARM}.get(type(msg))
        if msg_type is None:
            raise ConfigError(f"request message = {type(msg).__name__} must be Hello, Config or Arm")
        return self._await_reply(msg_type, seq, version)

    # -- the session ---------------------------------------------------------------------
    def hello(self) -> HelloReply:
        """Start a session (the device disarms); check the protocol version."""
        self.stream.write(b"\x00")  # ends whatever partial frame the device holds
        reply = self.request(Hello())
        if not isinstance(reply, HelloReply):  # pragma: no cover - _await_reply guarantees it
            raise HardwareError(f"HELLO answered with {reply!r}")
        if reply.protocol_version != PROTOCOL_VERSION:
            raise HardwareError(
                f"protocol version mismatch: device speaks {reply.protocol_version}, "
                f"host speaks {PROTOCOL_VERSION}"
            )
        self.device = reply
        return reply

    def configure(self, config: Config) -> None:
        """Send the configuration (only while disarmed); ConfigError if the device refuses it."""
        self.request(config)
        self.config = config
        self.telemetry.clear()
        # The device refuses ARM until it has sampled with the new channels: wait for it.
        if self.read_telemetry(timeout_s=max(self.reply_timeout_s, 3 * config.sample_period_s)) is None:
            raise HardwareError(f"no telemetry within {self.reply_timeout_s:g} s of CONFIG")

    def arm(self) -> None:
        """Arm (clears latched faults); HardwareError naming the faults if the device refuses."""
        self.request(Arm(arm=True))

    def disarm(self) -> None:
        self.request(Arm(arm=False))

    def command(self, fraction: float) -> int:
        """Send an actuator command, a fraction of full PWM in [-1, 1]; return its sequence."""
        return self.send(Command.from_fraction(fraction))

    def read_telemetry(self, timeout_s: float = 0.1) -> Telemetry | None:
        """The oldest queued telemetry frame, waiting up to ``timeout_s`` for one."""
        deadline = time.monotonic() + timeout_s
        while not self.telemetry:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.poll(left)
        return self.telemetry.popleft()

    def latest_telemetry(self, timeout_s: float = 0.1) -> Telemetry | None:
        """The newest telemetry frame (older queued ones are dropped)."""
        self.poll(0.0)
        t = self.read_telemetry(timeout_s)
        while self.telemetry:
            t = self.telemetry.popleft()
        return t
