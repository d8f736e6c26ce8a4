"""Stream Motion (J519) packets: byte layouts of both protocol generations.

Layouts follow the J519 packet layouts (docs/stream_motion.md; big-endian throughout). Each
packet is a frozen msgspec Struct plus one precompiled ``struct.Struct``; ``encode_*``
returns bytes, ``decode_*`` checks size, type and version and raises ``MalformedPacket``
(never anything else) so a receive loop can count bad traffic and carry on.

Gen A ("classic", types 0-3, float32 joints) is what the client speaks. Gen B (FANUC's
ROS 2 driver: 200/201/202, float64 commands, 256 B I/O) is implemented for the emulator
and for a future client. The Gen B command's u16 at offset 14 must be 0xFFFF: AIRO
measured that 0 makes the controller read the joints as XYZWPR, so ``encode_command_b``
writes 0xFFFF by default and the codec never lets it default to 0.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum

import msgspec

from handover.errors import CommunicationError

__all__ = [
    "PORT", "VERSION", "AXES", "MalformedPacket", "PacketType", "StatusBit", "IoType",
    "DataStyle", "LimitKind", "RobotStatusB",
    "Start", "Stop", "Command", "Status", "ThresholdRequest", "ThresholdResponse",
    "CommandB", "StatusB", "Capability",
    "encode_start", "encode_stop", "encode_command", "encode_status",
    "encode_threshold_request", "encode_threshold_response",
    "encode_command_b", "encode_status_b", "encode_capability",
    "decode_start", "decode_stop", "decode_command", "decode_status",
    "decode_threshold_request", "decode_threshold_response",
    "decode_command_b", "decode_status_b", "decode_capability", "peek_type",
    "START_SIZE", "COMMAND_SIZE", "STATUS_SIZE", "THRESHOLD_REQUEST_SIZE",
    "THRESHOLD_RESPONSE_SIZE", "COMMAND_B_SIZE", "STATUS_B_SIZE", "CAPABILITY_SIZE",
    "GEN_B_DATA_STYLE_JOINT",
]

PORT = 60015
"""UDP port of the controller; it replies to the sender's address."""
VERSION = 1
"""Gen A protocol version: v1 works on every controller."""
VERSION_B = 3
AXES = 9
"""Every position array on the wire has 9 entries (6 robot axes + 3 extended axes)."""
GEN_B_DATA_STYLE_JOINT = 0xFFFF
"""Offset-14 u16 of the Gen B command; 0 means XYZWPR on a real controller (E-stop)."""


class MalformedPacket(CommunicationError):
    """A datagram that is not a valid packet of the expected kind (size, type, version)."""


class PacketType(IntEnum):
    START = 0          # PC -> robot (8 B); the same number is the Gen A status (132 B)
    STATUS = 0
    COMMAND = 1
    STOP = 2
    THRESHOLD = 3
    CAPABILITY_GET = 7
    CAPABILITY_SET = 8
    START_B = 200
    COMMAND_B = 201
    STATUS_B = 202


class StatusBit(IntEnum):
    """Bits of the status byte (offset 12)."""
    READY = 0x01          # waiting for commands (TP program at IBGN start)
    COMMAND_RECEIVED = 0x02
    SYSRDY = 0x04         # servo ready, no alarm
    IN_MOTION = 0x08


class RobotStatusB(IntEnum):
    """Gen B ``robot_status`` byte (offset 13) [FD fanuc_client.cpp]."""
    IN_ERROR = 0x1
    TP_ENABLED = 0x2
    E_STOPPED = 0x4


class IoType(IntEnum):
    NONE = 0
    DI = 1
    DO = 2
    RI = 8
    RO = 9
    SI = 11
    SO = 12
    WI = 16
    WO = 17
    UI = 20
    UO = 21
    WSI = 26
    WSO = 27
    F = 35
    M = 36


class DataStyle(IntEnum):
    CARTESIAN = 0
    JOINT = 1


class LimitKind(IntEnum):
    VELOCITY = 0
    ACCELERATION = 1
    JERK = 2


Floats9 = tuple[float, float, float, float, float, float, float, float, float]
ZERO9: Floats9 = (0.0,) * 9  # type: ignore[assignment]


class Start(msgspec.Struct, frozen=True, kw_only=True):
    version: int = VERSION
    gen_b: bool = False


class Stop(msgspec.Struct, frozen=True, kw_only=True):
    version: int = VERSION


class Command(msgspec.Struct, frozen=True, kw_only=True):
    """Gen A command (64 B): one target per status, positions in deg (mm if linear)."""
    seq: int
    positions: Floats9
    last_data: bool = False
    data_style: int = DataStyle.JOINT
    rd_io_type: int = 0
    rd_io_index: int = 0
    rd_io_mask: int = 0
    wr_io_type: int = 0
    wr_io_index: int = 0
    wr_io_mask: int = 0
    wr_io_value: int = 0
    version: int = VERSION


class Status(msgspec.Struct, frozen=True, kw_only=True):
    """Gen A status (132 B): robot -> PC every period."""
    seq: int
    status: int
    time_stamp_ms: int
    cartesian: Floats9
    joints: Floats9
    current: Floats9
    rd_io_type: int = 0
    rd_io_index: int = 0
    rd_io_mask: int = 0
    rd_io_value: int = 0
    version: int = VERSION

    def has(self, bit: StatusBit) -> bool:
        return bool(self.status & bit)


class ThresholdRequest(msgspec.Struct, frozen=True, kw_only=True):
    axis: int          # 1..9
    kind: int          # LimitKind
    version: int = VERSION


class ThresholdResponse(msgspec.Struct, frozen=True, kw_only=True):
    """Limit table of one axis and kind; column k is the limit up to (k+1)*5 % of Vmax."""
    axis: int
    kind: int
    vmax_mm_s: int
    interval: int
    no_payload: tuple[float, ...]
    max_payload: tuple[float, ...]
    version: int = VERSION


class CommandB(msgspec.Struct, frozen=True, kw_only=True):
    """Gen B command (344 B), float64 positions in deg, 256 B of packed I/O."""
    seq: int
    positions: Floats9
    last_data: bool = False
    motion: bool = True          # do_motn_ctrl: 1 motion, 0 I/O only
    data_style: int = GEN_B_DATA_STYLE_JOINT
    io: bytes = bytes(256)
    version: int = VERSION_B


class StatusB(msgspec.Struct, frozen=True, kw_only=True):
    """Gen B status 202 (388 B)."""
    seq: int
    status: int
    robot_status: int
    contact_stop: int
    time_stamp_ms: int
    cartesian: Floats9
    joints: Floats9
    current: Floats9
    safety_scale: float = 1.0
    io: bytes = bytes(256)
    version: int = VERSION_B


class Capability(msgspec.Struct, frozen=True, kw_only=True):
    """Gen B capability get (7), set (8) and result (28 B)."""
    type: int = PacketType.CAPABILITY_GET
    version: int = VERSION_B
    id: int = 1
    sampling_rate_ms: int = 8
    start_move: int = 0
    available_version: int = VERSION_B
    rob_status_use_tcp: int = 0


_HEADER = struct.Struct(">II")
_START = _HEADER
_COMMAND = struct.Struct(">IIIBBHHBBHHHH9f")
_STATUS = struct.Struct(">IIIBBHHHI9f9f9f")
_THRESHOLD_REQUEST = struct.Struct(">IIII")
_THRESHOLD_RESPONSE = struct.Struct(">IIIIII20f20f")
_COMMAND_B = struct.Struct(">IIIBBH9d256s")
_STATUS_B = struct.Struct(">IIIBBBxI9f9f9ff256s")
_CAPABILITY = struct.Struct(">7I")

START_SIZE = _START.size                      # 8
COMMAND_SIZE = _COMMAND.size                  # 64
STATUS_SIZE = _STATUS.size                    # 132
THRESHOLD_REQUEST_SIZE = _THRESHOLD_REQUEST.size    # 16
THRESHOLD_RESPONSE_SIZE = _THRESHOLD_RESPONSE.size  # 184
COMMAND_B_SIZE = _COMMAND_B.size              # 344
STATUS_B_SIZE = _STATUS_B.size                # 388
CAPABILITY_SIZE = _CAPABILITY.size            # 28


def peek_type(data: bytes) -> int | None:
    """Packet type of a datagram (first u32), or None if it is shorter than a header."""
    if len(data) < _HEADER.size:
        return None
    return _HEADER.unpack_from(data)[0]


def _check(data: bytes, layout: struct.Struct, types: tuple[int, ...], what: str) -> tuple:
    if len(data) != layout.size:
        raise MalformedPacket(f"{what}: {len(data)} bytes, expected {layout.size}")
    fields = layout.unpack(data)
    if fields[0] not in types:
        raise MalformedPacket(f"{what}: packet type {fields[0]}, expected {types}")
    return fields


def _floats9(values, what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) > AXES:
        raise ValueError(f"{what}: {len(out)} axes, at most {AXES}")
    return out + (0.0,) * (AXES - len(out))


# --- Gen A ---------------------------------------------------------------------------

def encode_start(version: int = VERSION, *, gen_b: bool = False) -> bytes:
    return _START.pack(PacketType.START_B if gen_b else PacketType.START, version)


def decode_start(data: bytes) -> Start:
    kind, version = _check(data, _START, (PacketType.START, PacketType.START_B), "start")
    return Start(version=version, gen_b=kind == PacketType.START_B)


def encode_stop(version: int = VERSION) -> bytes:
    return _START.pack(PacketType.STOP, version)


def decode_stop(data: bytes) -> Stop:
    return Stop(version=_check(data, _START, (PacketType.STOP,), "stop")[1])


def encode_command(c: Command) -> bytes:
    return _COMMAND.pack(PacketType.COMMAND, c.version, c.seq, int(c.last_data),
                         c.rd_io_type, c.rd_io_index, c.rd_io_mask, c.data_style,
                         c.wr_io_type, c.wr_io_index, c.wr_io_mask, c.wr_io_value, 0,
                         *_floats9(c.positions, "command"))


def decode_command(data: bytes) -> Command:
    f = _check(data, _COMMAND, (PacketType.COMMAND,), "command")
    return Command(version=f[1], seq=f[2], last_data=bool(f[3]), rd_io_type=f[4],
                   rd_io_index=f[5], rd_io_mask=f[6], data_style=f[7], wr_io_type=f[8],
                   wr_io_index=f[9], wr_io_mask=f[10], wr_io_value=f[11],
                   positions=f[13:22])


def encode_status(s: Status) -> bytes:
    return _STATUS.pack(PacketType.STATUS, s.version, s.seq, s.status, s.rd_io_type,
                        s.rd_io_index, s.rd_io_mask, s.rd_io_value, s.time_stamp_ms,
                        *_floats9(s.cartesian, "cartesian"), *_floats9(s.joints, "joints"),
                        *_floats9(s.current, "current"))


def decode_status(data: bytes) -> Status:
    f = _check(data, _STATUS, (PacketType.STATUS,), "status")
    return Status(version=f[1], seq=f[2], status=f[3], rd_io_type=f[4], rd_io_index=f[5],
                  rd_io_mask=f[6], rd_io_value=f[7], time_stamp_ms=f[8],
                  cartesian=f[9:18], joints=f[18:27], current=f[27:36])


def encode_threshold_request(axis: int, kind: int, version: int = VERSION) -> bytes:
    return _THRESHOLD_REQUEST.pack(PacketType.THRESHOLD, version, axis, kind)


def decode_threshold_request(data: bytes) -> ThresholdRequest:
    f = _check(data, _THRESHOLD_REQUEST, (PacketType.THRESHOLD,), "threshold request")
    return ThresholdRequest(version=f[1], axis=f[2], kind=f[3])


def encode_threshold_response(r: ThresholdResponse) -> bytes:
    if len(r.no_payload) != 20 or len(r.max_payload) != 20:
        raise ValueError("threshold response: each payload column set has 20 entries")
    return _THRESHOLD_RESPONSE.pack(PacketType.THRESHOLD, r.version, r.axis, r.kind,
                                    r.vmax_mm_s, r.interval, *r.no_payload, *r.max_payload)


def decode_threshold_response(data: bytes) -> ThresholdResponse:
    f = _check(data, _THRESHOLD_RESPONSE, (PacketType.THRESHOLD,), "threshold response")
    values = f[6:46]
    if not all(math.isfinite(v) for v in values):
        raise MalformedPacket(f"threshold response axis {f[2]} kind {f[3]}: non-finite entry")
    return ThresholdResponse(version=f[1], axis=f[2], kind=f[3], vmax_mm_s=f[4],
                             interval=f[5], no_payload=values[:20], max_payload=values[20:])


# --- Gen B ---------------------------------------------------------------------------

def encode_command_b(c: CommandB) -> bytes:
    if len(c.io) != 256:
        raise ValueError("Gen B command: io block is 256 bytes")
    return _COMMAND_B.pack(PacketType.COMMAND_B, c.version, c.seq, int(c.last_data),
                           int(c.motion), c.data_style, *_floats9(c.positions, "command"),
                           c.io)


def decode_command_b(data: bytes) -> CommandB:
    f = _check(data, _COMMAND_B, (PacketType.COMMAND_B,), "Gen B command")
    return CommandB(version=f[1], seq=f[2], last_data=bool(f[3]), motion=bool(f[4]),
                    data_style=f[5], positions=f[6:15], io=f[15])


def encode_status_b(s: StatusB) -> bytes:
    return _STATUS_B.pack(PacketType.STATUS_B, s.version, s.seq, s.status, s.robot_status,
                          s.contact_stop, s.time_stamp_ms, *_floats9(s.cartesian, "cartesian"),
                          *_floats9(s.joints, "joints"), *_floats9(s.current, "current"),
                          s.safety_scale, s.io)


def decode_status_b(data: bytes) -> StatusB:
    f = _check(data, _STATUS_B, (PacketType.STATUS_B,), "Gen B status")
    return StatusB(version=f[1], seq=f[2], status=f[3], robot_status=f[4], contact_stop=f[5],
                   time_stamp_ms=f[6], cartesian=f[7:16], joints=f[16:25], current=f[25:34],
                   safety_scale=f[34], io=f[35])


def encode_capability(c: Capability) -> bytes:
    return _CAPABILITY.pack(c.type, c.version, c.id, c.sampling_rate_ms, c.start_move,
                            c.available_version, c.rob_status_use_tcp)


def decode_capability(data: bytes) -> Capability:
    f = _check(data, _CAPABILITY, (PacketType.CAPABILITY_GET, PacketType.CAPABILITY_SET),
               "capability")
    return Capability(type=f[0], version=f[1], id=f[2], sampling_rate_ms=f[3],
                      start_move=f[4], available_version=f[5], rob_status_use_tcp=f[6])
