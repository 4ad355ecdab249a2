"""The cell boards' wire protocol: framing, CRC, fixed-point fields and every message.

`fadm_drivers/PROTOCOL.md` is the specification for firmware authors; this module is its
one implementation on the host side (the bus master and the board emulator both use it).

Layering, from the wire up:

* A frame on the wire is `COBS(body) 0x00`: the delimiter 0x00 never occurs inside a frame,
  so a receiver resynchronises at the next 0x00 after garbage or a torn frame.
* `body = header(4) payload crc(2)`; header = version, board id, instruction, sequence;
  the CRC is CRC-16/USB over header + payload, low byte first.
* `Packet` is a CRC-checked body; `decode_request` / `decode_reply` turn it into a message
  dataclass, checking every length; `encode_request` / `encode_reply` do the reverse.

Message fields hold the raw wire integers (exact, what firmware sees); the `FixedPoint`
constants below convert between them and SI units, refusing what they cannot represent.
No rclpy, no I/O: pure functions and small classes.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar, Self

PROTOCOL_VERSION = 1

BROADCAST = 0xFE
"""Board id every board obeys; a broadcast request is never answered except by SYNC_* slots."""
MIN_BOARD_ID = 1
MAX_BOARD_ID = 0xFD
MAX_SYNC_BOARDS = 32
"""Most boards one SYNC_WRITE / SYNC_READ may list (keeps every body within MAX_BODY)."""

REPLY = 0x80
"""Set in the instruction byte of every reply, so a board never mistakes another board's reply
for a request on a shared half-duplex bus."""

HEADER = struct.Struct("<BBBB")  # version, board id, instruction, sequence
CRC_BYTES = 2
MIN_BODY = HEADER.size + CRC_BYTES
MAX_BODY = 253
"""Longest body. At most 253 bytes means every COBS block is shorter than 254, so COBS adds
exactly one byte, the code 0xFF never occurs, and every frame size is fixed by its payload."""
MAX_FRAME = MAX_BODY + 2  # + COBS overhead + delimiter

DEFAULT_BAUDRATE = 1_000_000
BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
TURNAROUND_MIN_S = 20e-6
TURNAROUND_MAX_S = 100e-6
"""A board starts its reply between these times after the end of the frame it follows."""
IDLE_TIMEOUT_S = 5e-3
"""A receiver drops a partial frame after this long without a byte (a torn frame), so the
next frame is not lost to it. Longer than a USB-serial adapter's 1 ms packet gap."""


def wire_time(n_bytes: int, baudrate: int = DEFAULT_BAUDRATE) -> float:
    """s to clock `n_bytes` out at `baudrate` 8N1, back to back."""
    return n_bytes * BITS_PER_BYTE / baudrate


# --------------------------------------------------------------------------------------------
# CRC-16/USB and COBS


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/USB: poly 0x8005 (reflected 0xA001), init 0xFFFF, refin/refout, xorout 0xFFFF.

    check("123456789") = 0xB4C8. It is CRC-16/MODBUS complemented at the end: without the
    complement, a frame with one 0x00 appended (a delimiter corrupted to 0x01, then a 0x00)
    always passes, since a CRC register fed its own low byte holds its high byte. It detects
    every error of 1 to 3 bits and every burst of up to 16 bits in frames this short, and any
    other corruption with probability 1 - 2**-16.
    """
    crc = 0xFFFF
    for byte in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ byte) & 0xFF]
    return crc ^ 0xFFFF


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing of at most MAX_BODY bytes: the result holds no 0x00."""
    if len(data) > MAX_BODY:
        raise ValueError(f"COBS body of {len(data)} bytes exceeds {MAX_BODY}")
    # Every zero-free block is shorter than 254 here, so each becomes (len + 1, block).
    return b"".join(bytes((len(block) + 1,)) + block for block in data.split(b"\x00"))


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of `cobs_encode` for one frame without its delimiter; None if it is not valid COBS."""
    out = bytearray()
    index, size = 0, len(data)
    while index < size:
        code = data[index]
        # 0xFF never occurs (bodies are short) and a block must not run past the frame.
        if code in (0x00, 0xFF) or index + code > size:
            return None
        out += data[index + 1 : index + code]
        index += code
        if index < size:
            out.append(0)
    return bytes(out)


# --------------------------------------------------------------------------------------------
# Fixed-point fields


class RangeError(ValueError):
    """A value cannot be carried by its field: not finite, or outside the field's range."""


@dataclass(frozen=True)
class FixedPoint:
    """A quantity carried as an integer count: SI value = count / per_unit.

    `lo`..`hi` is the range a receiver accepts, which may be narrower than the wire type.
    """

    name: str
    unit: str
    per_unit: int  # counts per SI unit
    lo: int
    hi: int

    def to_raw(self, value: float) -> int:
        """Counts for `value` (in `unit`), rounded to nearest; RangeError outside lo..hi."""
        if not math.isfinite(value):
            raise RangeError(f"{self.name} must be finite, got {value!r}")
        raw = round(value * self.per_unit)
        if not self.lo <= raw <= self.hi:
            raise RangeError(
                f"{self.name} {value!r} {self.unit} outside "
                f"[{self.lo / self.per_unit:g}, {self.hi / self.per_unit:g}] {self.unit}"
            )
        return raw

    def to_si(self, raw: int) -> float:
        """`raw` counts in `unit`."""
        return raw / self.per_unit

    def accepts(self, raw: int) -> bool:
        """Whether a receiver accepts `raw`."""
        return self.lo <= raw <= self.hi


STEER_RAW_MAX = round(math.pi * 10_000)  # 31416
STEER = FixedPoint("steer angle", "rad", 10_000, -STEER_RAW_MAX, STEER_RAW_MAX)
"""int16, 1e-4 rad, in (-pi, pi]; both +-31416 (= +-pi) are accepted and mean the same angle."""
STEER_HOLD = -0x8000
"""Steer command sentinel: hold the steering where it is now (outside STEER's range)."""
RATE = FixedPoint("rate", "rad/s", 1_000, -0x7FFF, 0x7FFF)
"""int16, 1e-3 rad/s: steer rate and wheel rate (+-32.767 rad/s; -32768 is never sent)."""
WHEEL_ANGLE_PER_RAD = 10_000
"""Wheel angle: int32, 1e-4 rad, wraps modulo 2**32 (every 59.6 h at 20 rad/s)."""
VOLTAGE = FixedPoint("supply voltage", "V", 1_000, 0, 0xFFFF)  # uint16, mV
TEMPERATURE = FixedPoint("temperature", "degC", 10, -0x8000, 0x7FFF)  # int16, 0.1 degC
WATCHDOG_MS_MIN = 10
WATCHDOG_MS_MAX = 10_000
WATCHDOG_MS_DEFAULT = 200


def wheel_angle_to_raw(angle: float, origin: int = 0) -> int:
    """int32 counts (1e-4 rad) of an accumulated wheel angle in rad, wrapped modulo 2**32.

    `origin`: the count at angle 0 (an encoder powers up at an arbitrary count).
    """
    if not math.isfinite(angle):
        raise RangeError(f"wheel angle must be finite, got {angle!r}")
    counts = round(angle * WHEEL_ANGLE_PER_RAD) + origin
    return ((counts + 0x8000_0000) % 0x1_0000_0000) - 0x8000_0000


def wheel_angle_delta(raw: int, previous: int) -> int:
    """Counts turned from `previous` to `raw`, across the int32 wrap (the shorter way)."""
    return ((raw - previous + 0x8000_0000) % 0x1_0000_0000) - 0x8000_0000


# --------------------------------------------------------------------------------------------
# Instructions, status and flags


class Instruction(enum.IntEnum):
    """Request instructions; a reply carries `instruction | REPLY`."""

    PING = 0x01
    CONFIG = 0x02
    SYNC_WRITE = 0x03
    SYNC_READ = 0x04
    ESTOP = 0x05
    CLEAR = 0x06


class Status(enum.IntFlag):
    """First payload byte of every reply: the outcome of the request it answers."""

    NONE = 0
    INSTRUCTION = 0x01  # unknown instruction, bad length or malformed field: nothing done
    RX_CRC = 0x02  # a corrupted frame was heard since this board's previous reply
    RANGE = 0x04  # a value out of range: refused, the previous target kept
    DISABLED = 0x08  # refused: e-stop or a hardware fault is latched
    ALERT = 0x80  # some LATCHED flag is set (read the state's flags)


class Flags(enum.IntFlag):
    """The state's flags byte."""

    NONE = 0
    OVERCURRENT = 0x01
    OVERTEMPERATURE = 0x02
    UNDERVOLTAGE = 0x04
    ESTOP = 0x08
    WATCHDOG = 0x10  # not latched: the watchdog holds the board stopped until the next command


LATCHED = Flags.OVERCURRENT | Flags.OVERTEMPERATURE | Flags.UNDERVOLTAGE | Flags.ESTOP
"""Flags that latch until CLEAR (or until the condition is gone and CLEAR comes) and disable the drive."""
HARDWARE_FAULTS = Flags.OVERCURRENT | Flags.OVERTEMPERATURE | Flags.UNDERVOLTAGE


class ProtocolError(ValueError):
    """A CRC-valid packet that is not a well-formed message of this protocol version."""


class VersionError(ProtocolError):
    """A packet of another protocol version (only PING and its reply are version-independent)."""


# --------------------------------------------------------------------------------------------
# Packets


@dataclass(frozen=True)
class Packet:
    """One CRC-checked frame body, without the CRC."""

    version: int
    board_id: int  # request: addressee (or BROADCAST); reply: the replying board
    instruction: int  # REPLY bit set in replies
    seq: int  # request sequence number, echoed by its replies
    payload: bytes

    @property
    def is_reply(self) -> bool:
        return bool(self.instruction & REPLY)


def _pack(layout: struct.Struct, *values: int) -> bytes:
    try:
        return layout.pack(*values)
    except struct.error as exc:
        raise ValueError(f"value out of its wire type ({layout.format}): {values}: {exc}") from exc


def encode_packet(packet: Packet) -> bytes:
    """Wire bytes of `packet`: COBS(header payload crc16) followed by the 0x00 delimiter."""
    body = _pack(HEADER, packet.version, packet.board_id, packet.instruction, packet.seq) + packet.payload
    body += crc16(body).to_bytes(CRC_BYTES, "little")
    return cobs_encode(body) + b"\x00"


def frame_bytes(payload_bytes: int) -> int:
    """Wire size of a frame with `payload_bytes` of payload: header, CRC, COBS byte, delimiter."""
    return HEADER.size + payload_bytes + CRC_BYTES + 2


# --------------------------------------------------------------------------------------------
# Requests


def _check_id(board_id: int, *, broadcast: bool) -> None:
    if not (MIN_BOARD_ID <= board_id <= MAX_BOARD_ID or (broadcast and board_id == BROADCAST)):
        raise ValueError(f"board id {board_id} outside {MIN_BOARD_ID}..{MAX_BOARD_ID}")


def _expect(payload: bytes, size: int, what: str) -> None:
    if len(payload) != size:
        raise ProtocolError(f"{what}: payload of {len(payload)} bytes, expected {size}")


def _sync_count(payload: bytes, entry: int, what: str) -> int:
    if not payload:
        raise ProtocolError(f"{what}: empty payload")
    count = payload[0]
    if not 1 <= count <= MAX_SYNC_BOARDS:
        raise ProtocolError(f"{what}: count {count} outside 1..{MAX_SYNC_BOARDS}")
    _expect(payload, 1 + count * entry, what)
    return count


def _check_sync_ids(ids: tuple[int, ...]) -> None:
    if not 1 <= len(ids) <= MAX_SYNC_BOARDS:
        raise ValueError(f"a sync request lists 1..{MAX_SYNC_BOARDS} boards, got {len(ids)}")
    for board_id in ids:
        _check_id(board_id, broadcast=False)
    if len(set(ids)) != len(ids):
        raise ValueError(f"a sync request lists a board twice: {ids}")


@dataclass(frozen=True)
class Ping:
    """Identify one board (never broadcast: the replies would collide)."""

    board_id: int
    instruction: ClassVar[Instruction] = Instruction.PING

    @property
    def address(self) -> int:
        return self.board_id

    def payload(self) -> bytes:
        _check_id(self.board_id, broadcast=False)
        return b""

    @classmethod
    def parse(cls, address: int, payload: bytes) -> Ping:
        _expect(payload, 0, "PING")
        return cls(address)


_WATCHDOG = struct.Struct("<H")


@dataclass(frozen=True)
class Config:
    """Set a board's watchdog (ms); BROADCAST sets every board's, without replies."""

    board_id: int
    watchdog_ms: int
    instruction: ClassVar[Instruction] = Instruction.CONFIG

    @property
    def address(self) -> int:
        return self.board_id

    def payload(self) -> bytes:
        _check_id(self.board_id, broadcast=True)
        return _pack(_WATCHDOG, self.watchdog_ms)

    @classmethod
    def parse(cls, address: int, payload: bytes) -> Config:
        _expect(payload, 2, "CONFIG")
        return cls(address, *_WATCHDOG.unpack(payload))


@dataclass(frozen=True)
class Command:
    """One board's entry in a SYNC_WRITE: raw STEER counts (or STEER_HOLD) and RATE counts."""

    board_id: int
    steer: int
    wheel_rate: int


_COMMAND = struct.Struct("<Bhh")


@dataclass(frozen=True)
class SyncWrite:
    """Broadcast setpoints; every listed board then replies with its State, in list order."""

    commands: tuple[Command, ...]
    instruction: ClassVar[Instruction] = Instruction.SYNC_WRITE

    @property
    def address(self) -> int:
        return BROADCAST

    @property
    def board_ids(self) -> tuple[int, ...]:
        return tuple(command.board_id for command in self.commands)

    def payload(self) -> bytes:
        _check_sync_ids(self.board_ids)
        return bytes((len(self.commands),)) + b"".join(
            _pack(_COMMAND, c.board_id, c.steer, c.wheel_rate) for c in self.commands
        )

    @classmethod
    def parse(cls, address: int, payload: bytes) -> SyncWrite:
        if address != BROADCAST:
            raise ProtocolError("SYNC_WRITE must be broadcast")
        count = _sync_count(payload, _COMMAND.size, "SYNC_WRITE")
        commands = tuple(Command(*_COMMAND.unpack_from(payload, 1 + i * _COMMAND.size)) for i in range(count))
        try:
            _check_sync_ids(tuple(c.board_id for c in commands))
        except ValueError as exc:
            raise ProtocolError(f"SYNC_WRITE: {exc}") from exc
        return cls(commands)


@dataclass(frozen=True)
class SyncRead:
    """Broadcast state read: every listed board replies with its State, in list order."""

    board_ids: tuple[int, ...]
    instruction: ClassVar[Instruction] = Instruction.SYNC_READ

    @property
    def address(self) -> int:
        return BROADCAST

    def payload(self) -> bytes:
        _check_sync_ids(self.board_ids)
        return bytes((len(self.board_ids), *self.board_ids))

    @classmethod
    def parse(cls, address: int, payload: bytes) -> SyncRead:
        if address != BROADCAST:
            raise ProtocolError("SYNC_READ must be broadcast")
        _sync_count(payload, 1, "SYNC_READ")
        ids = tuple(payload[1:])
        try:
            _check_sync_ids(ids)
        except ValueError as exc:
            raise ProtocolError(f"SYNC_READ: {exc}") from exc
        return cls(ids)


@dataclass(frozen=True)
class _Broadcastable:
    """A request with no payload, to one board or (the default) to all of them."""

    board_id: int = BROADCAST
    instruction: ClassVar[Instruction]

    @property
    def address(self) -> int:
        return self.board_id

    def payload(self) -> bytes:
        _check_id(self.board_id, broadcast=True)
        return b""

    @classmethod
    def parse(cls, address: int, payload: bytes) -> Self:
        _expect(payload, 0, cls.instruction.name)
        return cls(address)


@dataclass(frozen=True)
class Estop(_Broadcastable):
    """Latch the e-stop (BROADCAST: every board, no replies)."""

    instruction: ClassVar[Instruction] = Instruction.ESTOP


@dataclass(frozen=True)
class Clear(_Broadcastable):
    """Clear the e-stop and the latched faults whose cause is gone (BROADCAST: every board)."""

    instruction: ClassVar[Instruction] = Instruction.CLEAR


Request = Ping | Config | SyncWrite | SyncRead | Estop | Clear
_REQUESTS: dict[int, type[Request]] = {
    cls.instruction: cls for cls in (Ping, Config, SyncWrite, SyncRead, Estop, Clear)
}


def encode_request(request: Request, seq: int) -> bytes:
    """Wire bytes of `request` with sequence number `seq` (0..255)."""
    payload = request.payload()
    return encode_packet(Packet(PROTOCOL_VERSION, request.address, request.instruction, seq, payload))


def decode_request(packet: Packet) -> Request:
    """The request in `packet`; ProtocolError (VersionError) if it is not a valid one."""
    if packet.is_reply:
        raise ProtocolError("a reply, not a request")
    cls = _REQUESTS.get(packet.instruction)
    if cls is None:
        raise ProtocolError(f"unknown instruction 0x{packet.instruction:02X}")
    if cls is not Ping and packet.version != PROTOCOL_VERSION:
        raise VersionError(f"request of protocol version {packet.version}")
    return cls.parse(packet.board_id, packet.payload)


# --------------------------------------------------------------------------------------------
# Replies


@dataclass(frozen=True)
class Identity:
    """Reply to PING. Its layout never changes between protocol versions."""

    board_id: int
    status: Status
    protocol_version: int  # the header's version byte
    model: int  # uint16 board model code
    firmware: tuple[int, int, int]  # major, minor, patch
    cells: int  # cells the board drives (1)


_IDENTITY = struct.Struct("<BHBBBB")  # status, model, firmware major/minor/patch, cells


@dataclass(frozen=True)
class State:
    """Reply to SYNC_WRITE and SYNC_READ: a board's drives, in raw counts (see the FixedPoints)."""

    board_id: int
    status: Status
    steer: int  # STEER counts, (-pi, pi]
    steer_rate: int  # RATE counts
    wheel_angle: int  # int32 counts of 1e-4 rad, wrapping
    wheel_rate: int  # RATE counts
    flags: Flags
    watchdog_trips: int  # uint8, counts watchdog trips since power-up, wrapping
    voltage: int  # VOLTAGE counts (mV)
    temperature: int  # TEMPERATURE counts (0.1 degC)


_STATE = struct.Struct("<BhhihBBHh")


@dataclass(frozen=True)
class Ack:
    """Reply carrying only a status: to CONFIG, ESTOP, CLEAR, and to a refused unicast request."""

    board_id: int
    status: Status


Reply = Identity | State | Ack

IDENTITY_FRAME_BYTES = frame_bytes(_IDENTITY.size)
STATE_FRAME_BYTES = frame_bytes(_STATE.size)
ACK_FRAME_BYTES = frame_bytes(1)


def reply_frame_bytes(instruction: Instruction) -> int:
    """Wire size of the normal reply to `instruction`."""
    if instruction is Instruction.PING:
        return IDENTITY_FRAME_BYTES
    if instruction in (Instruction.SYNC_WRITE, Instruction.SYNC_READ):
        return STATE_FRAME_BYTES
    return ACK_FRAME_BYTES


def encode_reply(reply: Reply, seq: int, answering: int) -> bytes:
    """Wire bytes of `reply` to the request numbered `seq` with instruction `answering`.

    An Identity answers PING and goes out in its own `protocol_version`; a State answers
    SYNC_WRITE or SYNC_READ; an Ack answers anything. All but Identity use PROTOCOL_VERSION.
    """
    _check_id(reply.board_id, broadcast=False)
    version = PROTOCOL_VERSION
    if isinstance(reply, Identity):
        if answering != Instruction.PING:
            raise ValueError("an Identity answers PING")
        version = reply.protocol_version
        payload = _pack(_IDENTITY, reply.status, reply.model, *reply.firmware, reply.cells)
    elif isinstance(reply, State):
        if answering not in (Instruction.SYNC_WRITE, Instruction.SYNC_READ):
            raise ValueError("a State answers SYNC_WRITE or SYNC_READ")
        payload = _pack(
            _STATE,
            reply.status,
            reply.steer,
            reply.steer_rate,
            reply.wheel_angle,
            reply.wheel_rate,
            reply.flags,
            reply.watchdog_trips,
            reply.voltage,
            reply.temperature,
        )
    else:
        payload = bytes((reply.status,))
    return encode_packet(Packet(version, reply.board_id, answering | REPLY, seq, payload))


def decode_reply(packet: Packet) -> Reply:
    """The reply in `packet`; ProtocolError (VersionError) if it is not a valid one."""
    if not packet.is_reply:
        raise ProtocolError("a request, not a reply")
    if not MIN_BOARD_ID <= packet.board_id <= MAX_BOARD_ID:
        raise ProtocolError(f"reply from board id {packet.board_id}")
    instruction = packet.instruction & ~REPLY
    payload = packet.payload
    if instruction == Instruction.PING and len(payload) == _IDENTITY.size:
        status, model, major, minor, patch, cells = _IDENTITY.unpack(payload)
        return Identity(packet.board_id, Status(status), packet.version, model, (major, minor, patch), cells)
    if packet.version != PROTOCOL_VERSION:
        raise VersionError(f"reply of protocol version {packet.version}")
    if len(payload) == 1:
        return Ack(packet.board_id, Status(payload[0]))
    if instruction in (Instruction.SYNC_WRITE, Instruction.SYNC_READ) and len(payload) == _STATE.size:
        status, steer, steer_rate, wheel_angle, wheel_rate, flags, *rest = _STATE.unpack(payload)
        return State(
            packet.board_id, Status(status), steer, steer_rate, wheel_angle, wheel_rate, Flags(flags), *rest
        )
    raise ProtocolError(f"reply 0x{packet.instruction:02X} with a payload of {len(payload)} bytes")


# --------------------------------------------------------------------------------------------
# Streaming decoder


@dataclass(frozen=True)
class FrameError:
    """Bytes a FrameDecoder threw away: `kind` is crc, framing, overrun or idle."""

    kind: str
    size: int  # bytes discarded


class FrameDecoder:
    """Bytes in, CRC-valid packets out; never raises on any input, buffers less than MAX_FRAME bytes.

    Counters: `frames` (valid packets), `crc_errors` (well-formed COBS, wrong CRC) and
    `resyncs` (bytes dropped for any other reason: invalid COBS, too short, overlong, or a
    partial frame left idle longer than `idle_timeout`), `discarded_bytes`.
    """

    def __init__(self, idle_timeout: float | None = None) -> None:
        """`idle_timeout` (s): drop a partial frame when `feed`'s `now` moves on by more than it."""
        self.idle_timeout = idle_timeout
        self.frames = 0
        self.crc_errors = 0
        self.resyncs = 0
        self.discarded_bytes = 0
        self._buffer = bytearray()
        self._overrun = False  # dropping bytes up to the next delimiter
        self._last_byte_time: float | None = None

    @property
    def buffered(self) -> int:
        """Bytes received since the last delimiter (the partial frame)."""
        return len(self._buffer)

    def feed(self, data: bytes, now: float | None = None) -> list[Packet]:
        """The valid packets completed by `data` (`now`: arrival time in s, for the idle timeout)."""
        return [event for event in self.feed_events(data, now) if isinstance(event, Packet)]

    def feed_events(self, data: bytes, now: float | None = None) -> list[Packet | FrameError]:
        """Like `feed`, with the discarded frames too, in stream order."""
        events: list[Packet | FrameError] = []
        if now is not None and data:
            if (
                self.idle_timeout is not None
                and self._last_byte_time is not None
                and (self._buffer or self._overrun)
                and now - self._last_byte_time > self.idle_timeout
            ):
                self._discard(events, "idle")
                # The silence ends an overlong run too: the next frame must not be dropped with it.
                self._overrun = False
            self._last_byte_time = now
        start = 0
        while start < len(data):
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:], events)
                break
            self._append(data[start:end], events)
            self._end_frame(events)
            start = end + 1
        return events

    def _discard(self, events: list[Packet | FrameError], kind: str) -> None:
        size = len(self._buffer)
        self._buffer.clear()
        self.discarded_bytes += size
        if kind == "crc":
            self.crc_errors += 1
        else:
            self.resyncs += 1
        events.append(FrameError(kind, size))

    def _append(self, chunk: bytes, events: list[Packet | FrameError]) -> None:
        if self._overrun:
            self.discarded_bytes += len(chunk)
            return
        if len(self._buffer) + len(chunk) > MAX_FRAME - 1:  # longer than any frame without its 0x00
            self._buffer += chunk
            self._discard(events, "overrun")
            self._overrun = True
            return
        self._buffer += chunk

    def _end_frame(self, events: list[Packet | FrameError]) -> None:
        if self._overrun:
            self._overrun = False
            return
        if not self._buffer:
            return  # idle delimiter: a transmitter may send extra 0x00 to flush receivers
        body = cobs_decode(bytes(self._buffer))
        if body is None or len(body) < MIN_BODY:
            self._discard(events, "framing")
            return
        if crc16(body[:-CRC_BYTES]) != int.from_bytes(body[-CRC_BYTES:], "little"):
            self._discard(events, "crc")
            return
        self._buffer.clear()
        self.frames += 1
        version, board_id, instruction, seq = HEADER.unpack_from(body)
        events.append(Packet(version, board_id, instruction, seq, body[HEADER.size : -CRC_BYTES]))
