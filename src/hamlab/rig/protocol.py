"""The rig protocol, version 1, host side: COBS framing, CRC-16/CCITT-FALSE, messages.

The byte layouts are specified in ``firmware/PROTOCOL.md`` and implemented twice, here
and in ``firmware/core/protocol.c``; the tests round-trip every message through both.

A payload is ``version u8 | type u8 | seq u16 | body | crc u16`` (little-endian, CRC
over everything before it); on the wire it is COBS-encoded and ends with one ``0x00``.

Examples
--------
>>> wire = encode(Command(value=16384), seq=7)
>>> wire[-1]
0
>>> decoder = StreamDecoder()
>>> [(p.seq, p.message) for p in decoder.feed(b"\\x13\\x37garbage\\x00" + wire)]
[(7, Command(value=16384))]
>>> decoder.stats.framing_errors + decoder.stats.crc_errors
1
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

from hamlab.errors import ConfigError

PROTOCOL_VERSION = 1
HEADER = struct.Struct("<BBH")
CRC = struct.Struct("<H")
MAX_BODY = 40
MAX_PAYLOAD = HEADER.size + MAX_BODY + CRC.size
Q15_FULL = 32767
ADC_MAX_COUNTS = 1023
#: Sample rates the device accepts: divisors of its 1 kHz tick between 10 and 1000 Hz.
SAMPLE_RATES_HZ = tuple(r for r in range(10, 1001) if 1000 % r == 0)
#: The firmware's serial line, 8N1 (10 bits a byte): 1 Mbaud is exact on a 16 MHz
#: ATmega328P with the USART's double speed (``CORE_LINK_BAUD`` in firmware/core/core.h).
LINK_BAUD = 1_000_000
#: The share of a line one direction's periodic frames may fill (telemetry one way,
#: commands the other); the rest is for FAULT, ACK and NACK frames and timing slack.
LINE_BUDGET = 0.8
BITS_PER_BYTE = 10


def wire_bytes(body_len: int) -> int:
    """Bytes on the wire of a frame with a ``body_len``-byte body: COBS overhead and the
    delimiter included (the most COBS can add, so a bound for every frame of that size).

    >>> wire_bytes(32), wire_bytes(2)  # telemetry, command
    (40, 10)
    """
    n = HEADER.size + body_len + CRC.size
    return n + n // 254 + 1 + 1


#: A device frame this far behind the last one is a device restart, not a reordering.
RESYNC_WINDOW = 64


class MsgType(IntEnum):
    HELLO = 0x01
    CONFIG = 0x02
    ARM = 0x03
    COMMAND = 0x04
    HELLO_REPLY = 0x81
    TELEMETRY = 0x82
    FAULT = 0x83
    ACK = 0x84
    NACK = 0x85


class Board(IntEnum):
    NATIVE = 0
    ATMEGA328P = 1
    EMULATOR = 2


class Channel(IntEnum):
    ELBOW = 0
    ROD = 1
    PRESSURE_BICEPS = 2
    PRESSURE_TRICEPS = 3


class Status(IntFlag):
    CONFIGURED = 1 << 0
    ARMED = 1 << 1
    FAULT_LATCHED = 1 << 2
    ESTOP_INPUT = 1 << 3
    LIMIT_SWITCH_INPUT = 1 << 4
    ANGLE_OUTSIDE = 1 << 5
    ROD_OUTSIDE = 1 << 6
    COMMAND_CLAMPED = 1 << 7


class Fault(IntFlag):
    WATCHDOG = 1 << 0
    ANGLE_LOW = 1 << 1
    ANGLE_HIGH = 1 << 2
    ROD_LOW = 1 << 3
    ROD_HIGH = 1 << 4
    ESTOP = 1 << 5
    LIMIT_SWITCH = 1 << 6
    HW_RESET = 1 << 7


class NackReason(IntEnum):
    VERSION = 1
    UNKNOWN_TYPE = 2
    BAD_LENGTH = 3
    BAD_VALUE = 4
    NOT_CONFIGURED = 5
    BUSY = 6
    NOT_READY = 7
    NO_SAMPLE = 8


class ProtocolError(ValueError):
    """A frame that cannot be decoded (counted by :class:`StreamDecoder`, never raised by it)."""


# -- messages --------------------------------------------------------------------------


@dataclass(frozen=True)
class Hello:
    """Host → device: start a session (disarms; the reply carries the versions)."""


@dataclass(frozen=True)
class Config:
    """Host → device: sampling, channels, limits (ADC counts) and the command watchdog.

    Validated here with the device's own rules, so a bad value fails on the host with one
    line naming the field; the device re-checks (it trusts no input) and NACKs with the
    index of the field (``CONFIG_WIRE_FIELDS``).
    """

    sample_rate_hz: int = 200
    channel_mask: int = 0x0F
    telemetry_divider: int = 1
    angle_min_counts: int = 0
    angle_max_counts: int = ADC_MAX_COUNTS
    rod_min_counts: int = 0
    rod_max_counts: int = ADC_MAX_COUNTS
    max_command: int = Q15_FULL
    watchdog_ms: int = 50

    def __post_init__(self) -> None:
        for name in CONFIG_WIRE_FIELDS:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                raise ConfigError(f"rig config {name} = {v!r} must be an integer")
        if self.sample_rate_hz not in SAMPLE_RATES_HZ:
            raise ConfigError(
                f"rig config sample_rate_hz = {self.sample_rate_hz} must divide 1000 and lie in [10, 1000]"
            )
        if not 0 <= self.channel_mask <= 0x0F:
            raise ConfigError(f"rig config channel_mask = {self.channel_mask:#x} must be within 0x0..0xF")
        if not 1 <= self.telemetry_divider <= 255 or (
            self.sample_rate_hz // self.telemetry_divider > MAX_TELEMETRY_HZ
        ):
            raise ConfigError(
                f"rig config telemetry_divider = {self.telemetry_divider} must be in [1, 255] and keep "
                f"telemetry at most {MAX_TELEMETRY_HZ} Hz (sample rate {self.sample_rate_hz} Hz)"
            )
        for lo, hi in (("angle_min_counts", "angle_max_counts"), ("rod_min_counts", "rod_max_counts")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not 0 <= a < b <= ADC_MAX_COUNTS:
                raise ConfigError(f"rig config {lo}, {hi} = {a}, {b} must satisfy 0 <= min < max <= 1023")
        if not 0 <= self.max_command <= Q15_FULL:
            raise ConfigError(f"rig config max_command = {self.max_command} must be in [0, {Q15_FULL}]")
        if not 5 <= self.watchdog_ms <= 1000:
            raise ConfigError(f"rig config watchdog_ms = {self.watchdog_ms} must be in [5, 1000]")

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self.sample_rate_hz


#: Config fields in wire order (the NACK BAD_VALUE detail indexes this tuple).
CONFIG_WIRE_FIELDS = (
    "sample_rate_hz",
    "channel_mask",
    "telemetry_divider",
    "angle_min_counts",
    "angle_max_counts",
    "rod_min_counts",
    "rod_max_counts",
    "max_command",
    "watchdog_ms",
)


@dataclass(frozen=True)
class Arm:
    """Host → device: arm (clears latched faults) or disarm."""

    arm: bool


@dataclass(frozen=True)
class Command:
    """Host → device: the actuator command, Q15 (±32767 = ±full PWM). Its sequence number
    is the frame's."""

    value: int

    @classmethod
    def from_fraction(cls, fraction: float) -> Command:
        """The command for a fraction of full PWM in [-1, 1] (clipped there)."""
        if not math.isfinite(fraction):
            raise ConfigError(f"actuator command = {fraction!r} must be a finite fraction in [-1, 1]")
        return cls(value=round(min(max(fraction, -1.0), 1.0) * Q15_FULL))

    @property
    def fraction(self) -> float:
        return self.value / Q15_FULL


@dataclass(frozen=True)
class HelloReply:
    protocol_version: int
    firmware_version: tuple[int, int, int]
    board: int
    n_channels: int
    max_sample_rate_hz: int


@dataclass(frozen=True)
class Telemetry:
    """Device → host, once per ``telemetry_divider`` samples: raw counts and state."""

    time_us: int
    adc: tuple[int, int, int, int]  # elbow, rod, biceps pressure, triceps pressure
    status: Status
    faults: Fault
    last_command_seq: int
    output: int  # Q15 actually applied this sample
    crc_errors: int
    framing_errors: int
    frames_lost: int
    frames_reordered: int
    overruns: int
    tx_dropped: int

    @property
    def output_fraction(self) -> float:
        return self.output / Q15_FULL


@dataclass(frozen=True)
class FaultReport:
    """Device → host, once, when a trip disarms the device."""

    time_us: int
    new_faults: Fault
    faults: Fault
    adc_elbow: int
    adc_rod: int
    last_command_seq: int


@dataclass(frozen=True)
class Ack:
    type: int
    seq: int


@dataclass(frozen=True)
class Nack:
    type: int
    seq: int
    reason: int
    detail: int

    def describe(self, host_version: int = PROTOCOL_VERSION) -> str:
        try:
            reason = NackReason(self.reason).name
        except ValueError:
            reason = f"reason {self.reason}"
        what = _type_name(self.type)
        if self.reason == NackReason.BAD_VALUE and self.type == MsgType.CONFIG:
            fld = CONFIG_WIRE_FIELDS[self.detail] if self.detail < len(CONFIG_WIRE_FIELDS) else self.detail
            return f"device refused {what}: {reason} in field {fld}"
        if self.reason == NackReason.NOT_READY:
            return f"device refused {what}: {reason}, would trip at once: {Fault(self.detail)!r}"
        if self.reason == NackReason.VERSION:
            return (
                f"device refused {what}: protocol version mismatch, device speaks {self.detail}, "
                f"host speaks {host_version}"
            )
        return f"device refused {what}: {reason} (detail {self.detail})"


Message = Hello | Config | Arm | Command | HelloReply | Telemetry | FaultReport | Ack | Nack

_CONFIG = struct.Struct("<HBBHHHHHH")
_COMMAND = struct.Struct("<h")
_HELLO_REPLY = struct.Struct("<BBBBBBH")
_TELEMETRY = struct.Struct("<I4HHHHhHHHHHH")
_FAULT = struct.Struct("<IHHHHH")
_ACK = struct.Struct("<BH")
_NACK = struct.Struct("<BHBH")
BODY_LEN = {
    MsgType.HELLO: 0,
    MsgType.CONFIG: _CONFIG.size,
    MsgType.ARM: 1,
    MsgType.COMMAND: _COMMAND.size,
    MsgType.HELLO_REPLY: _HELLO_REPLY.size,
    MsgType.TELEMETRY: _TELEMETRY.size,
    MsgType.FAULT: _FAULT.size,
    MsgType.ACK: _ACK.size,
    MsgType.NACK: _NACK.size,
}

#: Telemetry is the longest periodic frame (40 bytes on the wire), COMMAND the host's (10).
TELEMETRY_WIRE_BYTES = wire_bytes(BODY_LEN[MsgType.TELEMETRY])
COMMAND_WIRE_BYTES = wire_bytes(BODY_LEN[MsgType.COMMAND])


def line_telemetry_hz(baud: int) -> int:
    """The most telemetry frames a second ``baud`` carries within :data:`LINE_BUDGET`.

    >>> line_telemetry_hz(1_000_000), line_telemetry_hz(115_200)
    (2000, 230)
    """
    return int(baud / BITS_PER_BYTE * LINE_BUDGET) // TELEMETRY_WIRE_BYTES


#: The most telemetry frames a second the firmware sends: one per sample at 1 kHz fits
#: its 1 Mbaud line (40 % of it), so the cap is the sample rate's.
MAX_TELEMETRY_HZ = min(1000, line_telemetry_hz(LINK_BAUD))


def line_load(rate_hz: float, baud: int) -> float:
    """The busier direction's share of a ``baud`` line at one telemetry frame and one
    COMMAND per sample (compare with :data:`LINE_BUDGET`).

    >>> round(line_load(1000, 1_000_000), 3), round(line_load(200, 115_200), 3)
    (0.4, 0.694)
    """
    return rate_hz * max(TELEMETRY_WIRE_BYTES, COMMAND_WIRE_BYTES) * BITS_PER_BYTE / baud


def _type_name(t: int) -> str:
    try:
        return MsgType(t).name
    except ValueError:
        return f"type {t:#04x}"


def pack(msg: Message) -> tuple[MsgType, bytes]:
    """The type and body of a message."""
    match msg:
        case Hello():
            return MsgType.HELLO, b""
        case Config():
            c = msg
            return MsgType.CONFIG, _CONFIG.pack(*(getattr(c, n) for n in CONFIG_WIRE_FIELDS))
        case Arm():
            return MsgType.ARM, bytes([1 if msg.arm else 0])
        case Command():
            return MsgType.COMMAND, _COMMAND.pack(msg.value)
        case HelloReply():
            h = msg
            return MsgType.HELLO_REPLY, _HELLO_REPLY.pack(
                h.protocol_version, *h.firmware_version, h.board, h.n_channels, h.max_sample_rate_hz
            )
        case Telemetry():
            t = msg
            return MsgType.TELEMETRY, _TELEMETRY.pack(
                t.time_us,
                *t.adc,
                int(t.status),
                int(t.faults),
                t.last_command_seq,
                t.output,
                t.crc_errors,
                t.framing_errors,
                t.frames_lost,
                t.frames_reordered,
                t.overruns,
                t.tx_dropped,
            )
        case FaultReport():
            f = msg
            return MsgType.FAULT, _FAULT.pack(
                f.time_us, int(f.new_faults), int(f.faults), f.adc_elbow, f.adc_rod, f.last_command_seq
            )
        case Ack():
            return MsgType.ACK, _ACK.pack(msg.type, msg.seq)
        case Nack():
            return MsgType.NACK, _NACK.pack(msg.type, msg.seq, msg.reason, msg.detail)
    raise TypeError(f"not a protocol message: {msg!r}")  # pragma: no cover


def unpack(msg_type: int, body: bytes) -> Message:
    """The message of a type and body; :class:`ProtocolError` if the length is wrong."""
    try:
        t = MsgType(msg_type)
    except ValueError:
        raise ProtocolError(f"unknown message type {msg_type:#04x}") from None
    if len(body) != BODY_LEN[t]:
        raise ProtocolError(f"{t.name} body is {len(body)} bytes, expected {BODY_LEN[t]}")
    if t is MsgType.HELLO:
        return Hello()
    if t is MsgType.CONFIG:
        # Unvalidated on purpose: a decoded frame is reported as sent, not re-judged.
        values = dict(zip(CONFIG_WIRE_FIELDS, _CONFIG.unpack(body), strict=True))
        cfg = object.__new__(Config)
        for k, v in values.items():
            object.__setattr__(cfg, k, v)
        return cfg
    if t is MsgType.ARM:
        return Arm(arm=body[0] != 0)
    if t is MsgType.COMMAND:
        return Command(value=_COMMAND.unpack(body)[0])
    if t is MsgType.HELLO_REPLY:
        pv, ma, mi, pa, board, nch, rate = _HELLO_REPLY.unpack(body)
        return HelloReply(pv, (ma, mi, pa), board, nch, rate)
    if t is MsgType.TELEMETRY:
        v = _TELEMETRY.unpack(body)
        return Telemetry(
            time_us=v[0],
            adc=(v[1], v[2], v[3], v[4]),
            status=Status(v[5]),
            faults=Fault(v[6]),
            last_command_seq=v[7],
            output=v[8],
            crc_errors=v[9],
            framing_errors=v[10],
            frames_lost=v[11],
            frames_reordered=v[12],
            overruns=v[13],
            tx_dropped=v[14],
        )
    if t is MsgType.FAULT:
        tu, new, allf, ae, ar, seq = _FAULT.unpack(body)
        return FaultReport(tu, Fault(new), Fault(allf), ae, ar, seq)
    if t is MsgType.ACK:
        return Ack(*_ACK.unpack(body))
    return Nack(*_NACK.unpack(body))


# -- framing ---------------------------------------------------------------------------


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0).

    >>> hex(crc16_ccitt_false(b"123456789"))
    '0x29b1'
    """
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no delimiter).

    >>> cobs_encode(bytes([0x11, 0x22, 0x00, 0x33])).hex()
    '0311220233'
    """
    out = bytearray([0])
    code_pos, code = 0, 1
    for byte in data:
        if byte == 0:
            out[code_pos] = code
            code_pos, code = len(out), 1
            out.append(0)
        else:
            out.append(byte)
            code += 1
            if code == 0xFF:
                out[code_pos] = code
                code_pos, code = len(out), 1
                out.append(0)
    out[code_pos] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Decode a COBS frame (no delimiter); :class:`ProtocolError` if malformed."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("zero byte inside a COBS frame")
        end = i + code
        if end > n:
            raise ProtocolError("COBS code runs past the end of the frame")
        block = data[i + 1 : end]
        if 0 in block:
            raise ProtocolError("zero byte inside a COBS frame")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def encode(msg: Message, seq: int, *, version: int = PROTOCOL_VERSION) -> bytes:
    """One wire frame: COBS(header | body | crc) followed by ``0x00``."""
    msg_type, body = pack(msg)
    payload = HEADER.pack(version & 0xFF, msg_type, seq & 0xFFFF) + body
    return cobs_encode(payload + CRC.pack(crc16_ccitt_false(payload))) + b"\x00"


@dataclass(frozen=True)
class Packet:
    """A decoded frame: its header and message."""

    version: int
    seq: int
    message: Message


@dataclass
class LinkStats:
    """What a :class:`StreamDecoder` has seen (never reset; compare snapshots)."""

    frames: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    version_errors: int = 0
    unknown: int = 0
    lost: int = 0
    reordered: int = 0
    resyncs: int = 0


@dataclass
class StreamDecoder:
    """Turns a byte stream into :class:`Packet` s; survives any garbage.

    Frames end at ``0x00``; a frame that fails COBS, length or CRC is counted and
    dropped. Sequence numbers are checked per stream: a gap counts as lost frames, a
    frame at or behind the last one as reordered (and is still returned, flagged by the
    counter; the caller decides), a jump back by more than :data:`RESYNC_WINDOW` as a
    device restart. Frames of another protocol version are counted; their NACK and HELLO
    REPLY bodies, frozen across versions, are still decoded so a mismatch can be reported.
    """

    max_frame: int = 2 * MAX_PAYLOAD
    stats: LinkStats = field(default_factory=LinkStats)
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _overflow: bool = field(default=False, repr=False)
    _last_seq: int | None = field(default=None, repr=False)

    def feed(self, data: bytes) -> list[Packet]:
        packets: list[Packet] = []
        for byte in data:
            if byte != 0:
                if len(self._buf) >= self.max_frame:
                    self._overflow = True
                    self._buf.clear()
                elif not self._overflow:
                    self._buf.append(byte)
                continue
            if self._overflow:
                self.stats.framing_errors += 1
                self._overflow = False
            elif self._buf:
                p = self._decode(bytes(self._buf))
                if p is not None:
                    packets.append(p)
            self._buf.clear()
        return packets

    def _decode(self, frame: bytes) -> Packet | None:
        try:
            payload = cobs_decode(frame)
        except ProtocolError:
            self.stats.framing_errors += 1
            return None
        if len(payload) < HEADER.size + CRC.size or len(payload) > MAX_PAYLOAD:
            self.stats.framing_errors += 1
            return None
        if crc16_ccitt_false(payload[:-2]) != CRC.unpack(payload[-2:])[0]:
            self.stats.crc_errors += 1
            return None
        version, msg_type, seq = HEADER.unpack(payload[: HEADER.size])
        body = payload[HEADER.size : -CRC.size]
        if version != PROTOCOL_VERSION:
            self.stats.version_errors += 1
            if msg_type not in (MsgType.NACK, MsgType.HELLO_REPLY):
                return None
        try:
            msg = unpack(msg_type, body)
        except ProtocolError:
            self.stats.unknown += 1
            return None
        self.stats.frames += 1
        self._track(seq)
        return Packet(version=version, seq=seq, message=msg)

    def _track(self, seq: int) -> None:
        if self._last_seq is None:
            self._last_seq = seq
            return
        d = (seq - self._last_seq) & 0xFFFF
        if d == 0 or d >= 0x8000:
            if d != 0 and 0x10000 - d > RESYNC_WINDOW:
                self.stats.resyncs += 1
                self._last_seq = seq
            else:
                self.stats.reordered += 1
            return
        self.stats.lost += d - 1
        self._last_seq = seq
