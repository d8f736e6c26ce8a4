"""The Stream Motion client that drives the real robot from the rt loop.

Lifecycle as in ros2_control: ``configure()`` (socket, defensive Stop, threshold tables
of every axis; blocking, before the loop), ``activate()`` (Start, wait for READY, first
command = the current joints), then per tick ``poll()`` + ``answer()`` (or ``read()`` +
``write()``), then ``deactivate()`` (last_data, wait for rest, Stop) and ``cleanup()``.

Inside the tick nothing blocks: ``poll()`` drains the non-blocking socket and returns the
newest status (or None); ``answer(q)`` sends one command for every status not yet
answered, each carrying that status's seq. After a status gap the missing seqs are sent
as catch-up commands interpolated from the last command to ``q``, so the controller's
buffer keeps one command per cycle (as FANUC's stream.cpp does). A command never runs
ahead of the newest status.

Every command is checked *before* it is sent, in the units the controller checks:
float32 degrees, FANUC axes (J3 = q3 - q2). Position range (URDF limits and the J2/J3
interaction), then finite-difference velocity / acceleration / jerk against the smaller
of the client's own bounds and ``table_fraction`` x the controller's tables over every
speed stage up to ``speed_margin`` x the flange-speed estimate. A violating command is
not sent; the caller gets a ``CommandResult`` that says why.

Radians and URDF convention in the API; degrees and FANUC convention only on the wire.
"""

from __future__ import annotations

import enum
import select
import signal
import socket
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from handover.adapters.fanuc import codec
from handover.adapters.fanuc.codec import LimitKind, StatusBit
from handover.adapters.fanuc.config import FanucConfig
from handover.adapters.fanuc.limits import LimitTables, LimitViolation, MotionHistory
from handover.errors import CommunicationError, RobotError, ValidationError
from handover.models.fanuc_coupling import (check_j2_j3_interaction, fanuc_to_urdf,
                                            urdf_to_fanuc)
from handover.rt_loop.pipeline import Result

__all__ = ["StreamMotionClient", "RobotStatus", "CommandResult", "Outcome", "DigitalWrite",
           "LifecycleState", "ClientCounters"]


_START_RETRY_S = 0.25


class LifecycleState(enum.Enum):
    UNCONFIGURED = "unconfigured"   # no socket
    INACTIVE = "inactive"           # socket and limit tables, no session
    ACTIVE = "active"               # streaming: every status must be answered


class Outcome(enum.IntEnum):
    SENT = 0
    NOT_ACTIVE = -1
    NOTHING_TO_ANSWER = -2
    NOT_FINITE = -3
    OUT_OF_RANGE = -4
    LIMIT = -5
    SEQUENCE = -6


class CommandResult(NamedTuple):
    """What became of a command: ``sent`` datagrams, or why none was sent."""
    outcome: Outcome
    sent: int = 0
    reason: str = ""
    violation: LimitViolation | None = None

    def __bool__(self) -> bool:
        return self.outcome == Outcome.SENT


class DigitalWrite(NamedTuple):
    """Up to 16 consecutive I/O points written by every command (type codes: codec.IoType)."""
    io_type: int
    index: int
    mask: int
    value: int


class RobotStatus(NamedTuple):
    """One status packet, converted: joints in rad, URDF convention."""
    seq: int
    time_stamp_ms: int
    q: np.ndarray
    bits: int
    digital_input: int
    received_at: float

    @property
    def ready(self) -> bool:
        return bool(self.bits & StatusBit.READY)

    @property
    def sysrdy(self) -> bool:
        return bool(self.bits & StatusBit.SYSRDY)

    @property
    def in_motion(self) -> bool:
        return bool(self.bits & StatusBit.IN_MOTION)

    @property
    def command_received(self) -> bool:
        return bool(self.bits & StatusBit.COMMAND_RECEIVED)


class ClientCounters:
    """What the client saw on the wire; ``as_dict()`` for telemetry."""

    __slots__ = ("statuses", "commands_sent", "catch_up_commands", "status_gaps",
                 "missed_statuses", "stale_statuses", "foreign_packets", "malformed_packets",
                 "unexpected_packets", "rejected_commands")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}


class StreamMotionClient:
    """Gen A (v1) Stream Motion client for one controller. One owner, one thread."""

    def __init__(self, config: FanucConfig, *, clock: Callable[[], float] = time.monotonic,
                 tables: LimitTables | None = None) -> None:
        self.config = config.validate()
        self.clock = clock
        self.state = LifecycleState.UNCONFIGURED
        self.tables = tables
        self.counters = ClientCounters()
        self.sock: socket.socket | None = None
        self.robot: tuple[str, int] | None = None
        self.history = MotionHistory(config.axes, config.period_s)
        self.latest: RobotStatus | None = None
        self.last_command_rad: np.ndarray | None = None
        self._recent_rad: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros(6),) * 3
        self.last_result = CommandResult(Outcome.NOT_ACTIVE)
        self.last_reply_latency_s = float("nan")
        self.stop_requested = False
        self.fault_text = ""
        self._raw_joints_deg = np.zeros(config.axes)
        self.target_rad: np.ndarray | None = None
        self.digital_output: DigitalWrite | None = None
        self._answered = 0                 # newest seq a command was sent for
        self._returned = 0                 # newest seq handed out by poll()
        self._own = np.rad2deg(np.array([config.velocity_limit, config.acceleration_limit,
                                         config.jerk_limit]))
        self._lower = np.array(config.joint_lower_rad)
        self._upper = np.array(config.joint_upper_rad)
        self._buf = bytearray(2048)

    # --- lifecycle ---------------------------------------------------------------------

    def configure(self) -> None:
        """Open the socket, stop any old session, read the limit tables of every axis."""
        if self.state is not LifecycleState.UNCONFIGURED:
            return
        cfg = self.config
        try:
            self.robot = (socket.gethostbyname(cfg.address), cfg.port)
        except OSError as exc:
            raise CommunicationError(f"cannot resolve robot address '{cfg.address}': {exc}") \
                from exc
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((cfg.local_address, cfg.local_port))
        self.sock.setblocking(False)
        self._send(codec.encode_stop(cfg.protocol_version))      # defensive Stop
        self._discard_for(2 * cfg.period_s)
        if self.tables is None:
            self.tables = self._query_tables()
        self.state = LifecycleState.INACTIVE

    def activate(self) -> RobotStatus:
        """Start streaming; return the first READY status after answering it.

        The Start is repeated every ``_START_RETRY_S`` until a status arrives (a lost
        datagram must not end the bring-up).
        """
        if self.state is LifecycleState.UNCONFIGURED:
            self.configure()
        if self.state is LifecycleState.ACTIVE:
            assert self.latest is not None
            return self.latest
        cfg = self.config
        self._answered = self._returned = 0
        self.latest = None
        self.stop_requested = False
        deadline = self.clock() + cfg.ready_timeout_s
        next_start = self.clock()
        while True:
            now = self.clock()
            if now >= deadline:
                self._send(codec.encode_stop(cfg.protocol_version))
                raise CommunicationError(
                    f"robot {cfg.address}:{cfg.port} sent no status with READY (bit 0) within "
                    f"{cfg.ready_timeout_s} s; is the TP program waiting at IBGN start?")
            if self.latest is None and now >= next_start:
                self._send(codec.encode_start(cfg.protocol_version))
                next_start = now + _START_RETRY_S
            self.wait(min(deadline, next_start) - now)
            status = self.poll()
            if status is None:
                continue
            self._answered = status.seq          # statuses before READY need no answer
            if status.ready:
                break
        self._first_command(status)
        self.state = LifecycleState.ACTIVE
        return status

    def deactivate(self) -> None:
        """last_data at the last commanded position, wait for rest, Stop.

        The last_data command is repeated with every status until READY clears (the
        controller ignores commands after it, so a repeat is harmless and a lost one is
        not fatal). The robot must already be at rest (the rt loop brings it there): a
        last_data command that breaks a limit is not sent; the session is then ended
        with a bare Stop (the controller hard-stops) and a RobotError.
        """
        if self.state is not LifecycleState.ACTIVE:
            return
        cfg = self.config
        deadline = self.clock() + cfg.stop_timeout_s
        failure = ""
        while True:
            if self.clock() >= deadline:
                failure = f"robot still READY or moving {cfg.stop_timeout_s} s after last_data"
                break
            self.wait(deadline - self.clock())
            status = self.poll()
            if status is None:
                continue
            if not status.ready and not status.in_motion:
                break
            if status.ready:
                result = self._send_last(status)
                if not result:
                    failure = f"last_data command refused: {result.reason}"
                    break
        self._stop_confirmed()
        self.state = LifecycleState.INACTIVE
        if failure:
            raise RobotError(failure)

    def _send_last(self, status: RobotStatus) -> CommandResult:
        assert self.last_command_rad is not None
        if self.pending:
            return self.answer(self.last_command_rad, last=True)
        return CommandResult(Outcome.SENT)

    def _stop_confirmed(self) -> None:
        """Send Stop until statuses cease (a few periods of silence), at most 3 times."""
        cfg = self.config
        for _ in range(3):
            self._send(codec.encode_stop(cfg.protocol_version))
            quiet_until = self.clock() + 4 * cfg.period_s
            got_status = False
            while self.clock() < quiet_until:
                if self.wait(quiet_until - self.clock()) and self.poll() is not None:
                    got_status = True
            if not got_status:
                return

    def cleanup(self) -> None:
        """Close the socket (deactivating first if needed)."""
        try:
            if self.state is LifecycleState.ACTIVE:
                self.deactivate()
        finally:
            if self.sock is not None:
                self.sock.close()
                self.sock = None
            self.state = LifecycleState.UNCONFIGURED

    def __enter__(self) -> StreamMotionClient:
        self.configure()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cleanup()

    def stop_on_sigterm(self) -> None:
        """SIGTERM sets ``stop_requested``; the owner's loop then stops and deactivates.

        Must be called from the main thread (Python delivers signals there).
        """
        def _handler(signum: int, frame: object) -> None:
            self.stop_requested = True
        signal.signal(signal.SIGTERM, _handler)

    # --- per tick ----------------------------------------------------------------------

    def fileno(self) -> int:
        assert self.sock is not None
        return self.sock.fileno()

    def wait(self, timeout_s: float) -> bool:
        """Block until a datagram is readable (for callers outside the rt tick)."""
        readable, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        return bool(readable)

    @property
    def pending(self) -> range:
        """Status seqs that still need a command, oldest first."""
        newest = self.latest.seq if self.latest is not None else 0
        return range(self._answered + 1, newest + 1)

    def poll(self) -> RobotStatus | None:
        """Drain the socket without blocking; the newest status not returned yet, or None."""
        if self.sock is None:
            return None
        fresh = None
        while True:
            try:
                n, addr = self.sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:       # ICMP: nothing listens at the robot address
                self.counters.malformed_packets += 1
                continue
            status = self._accept(bytes(self._buf[:n]), addr)
            if status is not None:
                fresh = status
        if fresh is None or fresh.seq <= self._returned:
            return None
        self._returned = fresh.seq
        return fresh

    def _accept(self, data: bytes, addr: tuple) -> RobotStatus | None:
        if addr != self.robot:
            self.counters.foreign_packets += 1
            return None
        if len(data) != codec.STATUS_SIZE or codec.peek_type(data) != codec.PacketType.STATUS:
            if len(data) == codec.THRESHOLD_RESPONSE_SIZE:
                self.counters.unexpected_packets += 1
            else:
                self.counters.malformed_packets += 1
            return None
        try:
            raw = codec.decode_status(data)
        except codec.MalformedPacket:
            self.counters.malformed_packets += 1
            return None
        if raw.version != self.config.protocol_version:   # not the session we started
            self.counters.malformed_packets += 1
            return None
        joints = np.array(raw.joints[:self.config.axes], dtype=float)
        if not np.all(np.isfinite(joints)):
            self.counters.malformed_packets += 1
            return None
        newest = self.latest.seq if self.latest is not None else 0
        if raw.seq <= newest:
            self.counters.stale_statuses += 1
            return None
        if newest and raw.seq > newest + 1:
            self.counters.status_gaps += 1
            self.counters.missed_statuses += raw.seq - newest - 1
        self.counters.statuses += 1
        status = RobotStatus(raw.seq, raw.time_stamp_ms,
                             fanuc_to_urdf(np.deg2rad(joints)), raw.status, raw.rd_io_value,
                             self.clock())
        self._raw_joints_deg = joints
        self.latest = status
        return status

    def answer(self, q_rad: np.ndarray, *, last: bool = False) -> CommandResult:
        """Send commands for every pending status, oldest first.

        ``q_rad`` is the position for the newest status, or one row per pending status.
        With one position and several pending statuses (a status gap), the missing ones
        are filled by ``_catch_up``. All are checked before the first is sent.
        """
        pending = self.pending
        if self.state is not LifecycleState.ACTIVE:
            return self._result(CommandResult(Outcome.NOT_ACTIVE, reason="client not active"))
        if not pending:
            return CommandResult(Outcome.NOTHING_TO_ANSWER, reason="no status to answer")
        q_rad = np.asarray(q_rad, dtype=float)
        if q_rad.ndim == 2:
            if len(q_rad) != len(pending):
                return self._result(CommandResult(
                    Outcome.SEQUENCE, reason=f"{len(q_rad)} positions for {len(pending)} "
                    "pending statuses"))
            steps = list(q_rad)
        else:
            steps = self._catch_up(q_rad, len(pending))
        return self._send_checked(list(pending), steps, last)

    def _catch_up(self, target: np.ndarray, n: int) -> list[np.ndarray]:
        """n positions ending at target: constant jerk from the last command's position,
        velocity and acceleration (a straight line would break the jerk limit)."""
        if n == 1:
            return [target]
        q0, q1, q2 = self._recent_rad
        dt = self.config.period_s
        v0 = (q0 - q1) / dt
        a0 = (q0 - 2.0 * q1 + q2) / (dt * dt)
        horizon = n * dt
        c = (target - q0 - v0 * horizon - 0.5 * a0 * horizon**2) / horizon**3
        steps = []
        for i in range(1, n):
            t = i * dt
            steps.append(q0 + v0 * t + 0.5 * a0 * t * t + c * t**3)
        steps.append(target)
        return steps

    def send_command(self, q_rad: np.ndarray, *, seq: int, last: bool = False) -> CommandResult:
        """Send one command for status ``seq``, which must be the oldest pending one."""
        if self.state is not LifecycleState.ACTIVE:
            return self._result(CommandResult(Outcome.NOT_ACTIVE, reason="client not active"))
        pending = self.pending
        if not pending or seq != pending[0]:
            return self._result(CommandResult(
                Outcome.SEQUENCE, reason=f"seq {seq} is not the oldest unanswered status "
                f"({pending[0] if pending else 'none pending'})"))
        return self._send_checked([seq], [np.asarray(q_rad, dtype=float)], last)

    def hold(self) -> CommandResult:
        """Answer with the last commanded position (only valid at rest)."""
        assert self.last_command_rad is not None
        return self.answer(self.last_command_rad)

    def read(self, t: float, period: float) -> Result:
        """ros2_control ``read``: take in statuses. ERROR on an alarm (SYSRDY cleared) or
        when no status came for ``status_timeout_s``; DEACTIVATE when the program left
        IBGN (READY cleared). ``fault_text`` says which."""
        status = self.poll()
        if self.state is not LifecycleState.ACTIVE:
            return Result.OK
        if status is None:
            assert self.latest is not None
            silent = self.clock() - self.latest.received_at
            if silent > self.config.status_timeout_s:
                self.fault_text = (f"no status from the robot for {silent * 1000:.0f} ms "
                                   f"(status_timeout_s = {self.config.status_timeout_s})")
                return Result.ERROR
            return Result.OK
        if not status.sysrdy:
            self.fault_text = f"robot cleared SYSRDY at seq {status.seq} (alarm or E-stop)"
            return Result.ERROR
        if not status.ready:
            self.fault_text = f"robot left IBGN (READY cleared) at seq {status.seq}"
            return Result.DEACTIVATE
        return Result.OK

    def write(self, t: float, period: float) -> Result:
        """ros2_control ``write``: answer pending statuses with ``target_rad``."""
        if not self.pending:
            return Result.OK
        target = self.target_rad if self.target_rad is not None else self.last_command_rad
        return Result.OK if self.answer(target) else Result.ERROR

    # --- checks and sending -----------------------------------------------------------

    def check(self, q_rad: np.ndarray) -> CommandResult | np.ndarray:
        """The wire positions (float32 deg, FANUC axes) of q, or why q must not be sent.

        Checks position only; ``_send_checked`` adds the rate checks in sequence.
        """
        if q_rad.shape != (self.config.axes,) or not np.all(np.isfinite(q_rad)):
            return CommandResult(Outcome.NOT_FINITE, reason=f"command is not {self.config.axes} "
                                 f"finite joint angles: {q_rad!r}")
        outside = (q_rad < self._lower) | (q_rad > self._upper)
        if outside.any():
            i = int(np.argmax(outside))
            return CommandResult(Outcome.OUT_OF_RANGE, reason=(
                f"joint_{i + 1} = {q_rad[i]:.4f} rad is outside {self._lower[i]:.4f} <= "
                f"q <= {self._upper[i]:.4f} rad"))
        try:
            check_j2_j3_interaction(q_rad)
        except ValidationError as exc:
            return CommandResult(Outcome.OUT_OF_RANGE, reason=str(exc))
        return np.float32(np.rad2deg(urdf_to_fanuc(q_rad))).astype(float)

    def limits_for(self, q_deg: np.ndarray) -> np.ndarray:
        """(3, axes) rate bounds (deg units) for commanding q_deg next."""
        assert self.tables is not None
        speed = self.history.speed_mm_s(q_deg) * self.config.speed_margin \
            + self.tables.vmax_mm_s / 20.0
        table = self.tables.lowest_up_to(speed, self.config.payload_fraction)[:, :self.config.axes]
        return np.minimum(self._own, table * self.config.table_fraction)

    @property
    def own_limits_rad(self) -> np.ndarray:
        """(3, axes) the client's own velocity / acceleration / jerk bounds, rad units."""
        return np.deg2rad(self._own)

    def command_bounds_rad(self) -> np.ndarray:
        """(3, axes) bounds, rad units per FANUC axis, that the client will not refuse at
        any flange speed up to Vmax: the own bounds and ``table_fraction`` x the tables'
        minimum over every stage. For planners that must stay inside the checks."""
        if self.tables is None:
            return self.own_limits_rad
        table = self.tables.lowest_up_to(self.tables.vmax_mm_s, self.config.payload_fraction)
        return np.deg2rad(np.minimum(self._own, table[:, :self.config.axes]
                                     * self.config.table_fraction))

    def _send_checked(self, seqs: list[int], steps: list[np.ndarray], last: bool) -> CommandResult:
        snapshot = self.history.snapshot()
        wire = []
        for q in steps:
            checked = self.check(q)
            if isinstance(checked, CommandResult):
                self.history.restore(snapshot)
                return self._result(checked)
            violation = self.history.check(checked, self.limits_for(checked))
            if violation is not None:
                self.history.restore(snapshot)
                return self._result(CommandResult(Outcome.LIMIT, reason=violation.describe(),
                                                  violation=violation))
            self.history.push(checked)
            wire.append(checked)
        for i, (seq, q_deg) in enumerate(zip(seqs, wire)):
            self._send_command(seq, q_deg, last and i == len(seqs) - 1)
        self.counters.catch_up_commands += len(seqs) - 1
        for q in steps:
            self._recent_rad = (np.array(q, dtype=float), self._recent_rad[0],
                                self._recent_rad[1])
        self.last_command_rad = np.array(steps[-1], dtype=float)
        self._answered = seqs[-1]
        if self.latest is not None and self.latest.seq == seqs[-1]:
            self.last_reply_latency_s = self.clock() - self.latest.received_at
        return self._result(CommandResult(Outcome.SENT, sent=len(seqs)))

    def _result(self, result: CommandResult) -> CommandResult:
        if result.outcome < Outcome.NOTHING_TO_ANSWER:
            self.counters.rejected_commands += 1
        self.last_result = result
        return result

    def _first_command(self, status: RobotStatus) -> None:
        joints = self._raw_joints_deg
        self.history.reset(joints)
        self.last_command_rad = status.q.copy()
        self._recent_rad = (status.q.copy(), status.q.copy(), status.q.copy())
        self._send_command(status.seq, joints, False)
        self._answered = status.seq
        self.last_reply_latency_s = self.clock() - status.received_at

    def _send_command(self, seq: int, q_deg: np.ndarray, last: bool) -> None:
        cfg = self.config
        io = self.digital_output or DigitalWrite(0, 0, 0, 0)
        self._send(codec.encode_command(codec.Command(
            seq=seq, positions=tuple(q_deg), last_data=last, version=cfg.protocol_version,
            rd_io_type=cfg.read_io_type, rd_io_index=cfg.read_io_index,
            rd_io_mask=cfg.read_io_mask, wr_io_type=io.io_type, wr_io_index=io.index,
            wr_io_mask=io.mask, wr_io_value=io.value)))
        self.counters.commands_sent += 1

    def set_gripper(self, closed: bool) -> None:
        """Drive the gripper output (``gripper_io_*``) with every following command."""
        cfg = self.config
        self.digital_output = DigitalWrite(cfg.gripper_io_type, cfg.gripper_io_index, 1,
                                           int(closed))

    def _send(self, data: bytes) -> None:
        assert self.sock is not None and self.robot is not None
        try:
            self.sock.sendto(data, self.robot)
        except OSError as exc:
            raise CommunicationError(f"send to {self.robot[0]}:{self.robot[1]} failed: {exc}") \
                from exc

    # --- bring-up helpers (blocking, outside the loop) -------------------------------

    def _discard_for(self, seconds: float) -> None:
        end = self.clock() + seconds
        while self.clock() < end:
            if self.wait(end - self.clock()):
                self._drain_raw(lambda data, addr: None)

    def _drain_raw(self, sink: Callable[[bytes, tuple], None]) -> None:
        assert self.sock is not None
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue
            if addr != self.robot:
                self.counters.foreign_packets += 1
                continue
            sink(data, addr)

    def _query_tables(self) -> LimitTables:
        cfg = self.config
        replies: dict[tuple[int, int], codec.ThresholdResponse] = {}

        def sink(data: bytes, addr: tuple) -> None:
            if len(data) != codec.THRESHOLD_RESPONSE_SIZE:
                self.counters.unexpected_packets += 1
                return
            try:
                r = codec.decode_threshold_response(data)
            except codec.MalformedPacket:
                self.counters.malformed_packets += 1
                return
            replies[(r.axis, r.kind)] = r

        for axis in range(1, cfg.axes + 1):
            for kind in LimitKind:
                key = (axis, int(kind))
                for _ in range(cfg.threshold_retries):
                    self._send(codec.encode_threshold_request(axis, kind, cfg.protocol_version))
                    end = self.clock() + cfg.threshold_timeout_s
                    while key not in replies and self.clock() < end:
                        if self.wait(end - self.clock()):
                            self._drain_raw(sink)
                    if key in replies:
                        break
                else:
                    raise CommunicationError(
                        f"robot {cfg.address}:{cfg.port} did not answer the threshold request "
                        f"for axis {axis} kind {kind.name.lower()} ({cfg.threshold_retries} "
                        f"tries, {cfg.threshold_timeout_s} s each)")
        try:
            return LimitTables.from_responses(replies, cfg.axes)
        except ValueError as exc:
            raise CommunicationError(f"robot limit tables unusable: {exc}") from exc
