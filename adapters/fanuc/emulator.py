"""A FANUC R-30iB Plus Stream Motion controller, emulated in its own process over UDP.

``handover sim-robot fanuc --address 127.0.0.1:60015`` serves the robot side of J519 so
that the real client can be tested without a robot. It implements the 14 controller
behaviours listed in docs/stream_motion.md (numbers below match that list):

 1. status every period to the Start's sender, seq from 1, ms time stamp; Stop ends it;
 2. bits: SYSRDY unless alarmed, READY while the scripted TP program waits at IBGN start
    (``ibgn_delay_cycles`` after Start), COMMAND_RECEIVED after the first command,
    IN_MOTION while a reported joint moves faster than 1 deg/s;
 3. 184-byte threshold replies from assumed LR Mate tables (``limits.lrmate_assumed_tables``),
    optionally none while waiting at IBGN start;
 4. first command must equal the current position, else MOTN-720;
 5. per-cycle finite-difference velocity / acceleration / jerk of the executed commands
    against the tables interpolated by flange-speed stage and payload: Gen A alarms
    (MOTN-720/721/722), clears READY and SYSRDY, stops and ignores further commands;
    Gen B smooths the command to the limits instead;
 6. ``$PKT_STACK`` buffer: command seq s is executed ``buffer_cycles`` periods after
    status s; a missing command with a later one buffered is interpolated (counted as
    missed); an empty buffer is an underflow: MOTN-603 (alarm mode) or coast at the last
    velocity for ``coast_cycles`` then hard stop with no alarm (coast mode, as measured on a
    Gen B CRX); ``--underflow`` chooses;
 7. sequence rules: seq ahead of the latest status is ignored; duplicates and
    out-of-order packets are counted, the latest command for a seq wins; a command that
    arrives after its execution cycle is late;
 8. last_data=1: the program leaves IBGN there, later commands are ignored, status
    continues until Stop;
 9. Stop without a prior last_data is recorded as an unclean stop;
10. a Start from a second address or an unknown packet type raises HOST-380; a Start
    above ``$STMO.$USABLE_VER`` raises an alarm and gets no status;
11. one data_style per session (joint, as the scripted program is set up): another style
    raises MOTN-156; a Gen B command whose offset-14 field is not 0xFFFF is read as
    XYZWPR and ends in an E-stop;
12. NaN, infinite or out-of-stroke positions raise MOTN-625;
13. command-to-feedback lag (buffer + ``servo_lag_ms``), injected drops, duplicates,
    reordering and delays in both directions (seeded);
14. E-stop (SIGUSR1 or item 11): motion stops at once, status keeps flowing: in_error
    first, SYSRDY (motion possible) cleared the next period, e_stopped the one after.

What a real controller does that is not emulated: Cartesian streaming (no IK here), motor
currents (reported as zeros), MOTN-607 on reconnecting without a Stop (unconfirmed).
The alarm log and counters are written as JSON on exit with ``--report FILE``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import signal
import socket
import time
from collections import deque
from typing import Any

import msgspec
import numpy as np

from handover.adapters.fanuc import codec
from handover.adapters.fanuc.codec import LimitKind, PacketType, RobotStatusB, StatusBit
from handover.adapters.fanuc.config import (MAX_PAYLOAD_KG, UNDERFLOW_MODES, EmulatorConfig,
                                            load_fanuc_config)
from handover.adapters.fanuc.limits import (LimitTables, MotionHistory, flange_pose,
                                            lrmate_assumed_tables)
from handover.errors import ConfigError, ValidationError
from handover.models.fanuc_coupling import fanuc_to_urdf

__all__ = ["add_arguments", "main", "ControllerEmulator", "EmulatorOptions", "Faults",
           "AXIS_RANGE_DEG"]

# Controller axis ranges of the LR Mate 200iD/7L, FANUC convention (J3 = forearm angle).
AXIS_RANGE_DEG = np.array([(-170.0, 170.0), (-100.0, 145.0), (-70.0, 213.0),
                           (-190.0, 190.0), (-125.0, 125.0), (-360.0, 360.0)])
_MOVING_DEG_S = 1.0           # bit 3 threshold [AIRO]
_JUMP_TOLERANCE_DEG = 0.01    # first command vs current position [UA]
_PKT_STACK = 10
_LIMIT_ALARMS = {LimitKind.VELOCITY: "MOTN-720", LimitKind.ACCELERATION: "MOTN-721",
                 LimitKind.JERK: "MOTN-722"}
_KIND_BY_NAME = {"velocity": LimitKind.VELOCITY, "acceleration": LimitKind.ACCELERATION,
                 "jerk": LimitKind.JERK}


class Faults:
    """Seeded fault injection for one direction: drop, duplicate, reorder, delay."""

    def __init__(self, *, drop: float = 0.0, duplicate: float = 0.0, reorder: float = 0.0,
                 delay_prob: float = 0.0, delay_s: float = 0.0, period_s: float = 0.008,
                 rng: random.Random) -> None:
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self.delay_prob, self.delay_s, self.period_s = delay_prob, delay_s, period_s
        self.rng = rng
        self.counts = {"dropped": 0, "duplicated": 0, "reordered": 0, "delayed": 0}

    def apply(self, item: Any, now: float) -> list[tuple[float, Any]]:
        """(due time, item) pairs to deliver instead of ``item`` now."""
        r = self.rng.random
        if r() < self.drop:
            self.counts["dropped"] += 1
            return []
        due = now
        if r() < self.reorder:          # overtaken by the next packet of this direction
            self.counts["reordered"] += 1
            due += 1.5 * self.period_s
        elif r() < self.delay_prob:
            self.counts["delayed"] += 1
            due += self.delay_s
        out = [(due, item)]
        if r() < self.duplicate:
            self.counts["duplicated"] += 1
            out.append((due, item))
        return out


class EmulatorOptions:
    """Everything that shapes one emulator run (built from the command line)."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = codec.PORT, period_ms: int = 8,
                 emulator: EmulatorConfig = EmulatorConfig(), usable_version: int = 1,
                 usable_version_b: int = 3, thresholds_at_ibgn: bool = True,
                 initial_joints_deg: np.ndarray | None = None,
                 digital_inputs: dict[int, bool] | None = None,
                 faults_in: dict | None = None, faults_out: dict | None = None,
                 seed: int = 0, tables: LimitTables | None = None) -> None:
        self.host, self.port, self.period_ms = host, port, period_ms
        self.emulator = emulator
        self.usable_version, self.usable_version_b = usable_version, usable_version_b
        self.thresholds_at_ibgn = thresholds_at_ibgn
        self.initial_joints_deg = (np.zeros(6) if initial_joints_deg is None
                                   else np.asarray(initial_joints_deg, dtype=float))
        self.digital_inputs = digital_inputs or {}
        self.faults_in = faults_in or {}
        self.faults_out = faults_out or {}
        self.seed = seed
        self.tables = tables or lrmate_assumed_tables()

    @property
    def period_s(self) -> float:
        return self.period_ms / 1000.0


class _Session:
    """State of one Start..Stop session with one peer."""

    def __init__(self, peer: tuple[str, int], gen_b: bool, version: int) -> None:
        self.peer, self.gen_b, self.version = peer, gen_b, version
        self.seq = 0                      # last status seq sent
        self.cycles = 0
        self.ready = False
        self.left_ibgn = False            # READY can never come back in this session
        self.command_received = False
        self.first_seq: int | None = None
        self.last_executed = 0
        self.buffer: dict[int, tuple[np.ndarray, bool]] = {}
        self.finished = False             # last_data executed
        self.last_data_seen = False
        self.coast_left = 0
        self.coast_velocity = np.zeros(6)
        self.read_io = (0, 0, 0)          # type, index, mask requested by the last command
        self.sent_at: dict[int, float] = {}


class ControllerEmulator:
    """The controller: one UDP socket, one period clock, one robot."""

    def __init__(self, options: EmulatorOptions) -> None:
        self.o = options
        self.period_s = options.period_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((options.host, options.port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        rng = random.Random(options.seed)
        self.faults_in = Faults(period_s=self.period_s, rng=random.Random(rng.random()),
                                **options.faults_in)
        self.faults_out = Faults(period_s=self.period_s, rng=random.Random(rng.random()),
                                 **options.faults_out)
        self.inbox: list[tuple[float, tuple[bytes, tuple]]] = []
        self.outbox: list[tuple[float, tuple[bytes, tuple]]] = []
        self.t0 = time.monotonic()
        self.session: _Session | None = None
        self.q_exec = np.array(options.initial_joints_deg[:6], dtype=float)
        self.history = MotionHistory(6, self.period_s)
        self.history.reset(self.q_exec)
        lag_cycles = int(round(options.emulator.servo_lag_ms / options.period_ms))
        self.lag_line: deque[np.ndarray] = deque([self.q_exec.copy()] * (lag_cycles + 1),
                                                 maxlen=lag_cycles + 1)
        self.q_reported = self.q_exec.copy()
        self.in_motion = False
        self.alarmed = False
        self.estop_stage = 0              # 0 none, 1 in_error, 2 + no SYSRDY, 3 + e_stopped
        self.estop_requested = False
        self.io: dict[tuple[int, int], bool] = {
            (int(codec.IoType.DI), i): v for i, v in options.digital_inputs.items()}
        self.alarms: list[dict] = []
        self.events: list[dict] = []
        self.reply_latency_s: list[float] = []
        self.counters = {k: 0 for k in (
            "sessions", "statuses_sent", "commands_received", "commands_executed",
            "duplicates", "reordered", "late", "ahead", "missed", "underflows",
            "ignored_not_ready", "ignored_after_last", "ignored_stopped", "buffer_overflow",
            "foreign_packets", "unknown_packets", "malformed", "threshold_replies",
            "thresholds_withheld", "capability_replies", "clean_stops", "unclean_stops",
            "stops_without_session", "smoothed", "overruns", "alarms",
            "unanswered_statuses")}
        self.running = True

    # --- bookkeeping -------------------------------------------------------------------

    def now_s(self) -> float:
        return time.monotonic() - self.t0

    def _cycle_no(self) -> int:
        return self.session.seq if self.session else 0

    def alarm(self, code: str, message: str, *, stops_motion: bool = True) -> None:
        self.alarms.append({"t_s": round(self.now_s(), 4), "seq": self._cycle_no(),
                            "code": code, "message": message, "stops_motion": stops_motion})
        self.counters["alarms"] += 1
        if stops_motion:
            self.alarmed = True
            self._halt()

    def event(self, kind: str, message: str) -> None:
        self.events.append({"t_s": round(self.now_s(), 4), "seq": self._cycle_no(),
                            "kind": kind, "message": message})

    def _halt(self) -> None:
        """Hard stop: the commanded position freezes, READY goes, commands are ignored."""
        s = self.session
        if s is not None:
            s.ready = False
            s.left_ibgn = True
            s.buffer.clear()
            s.coast_left = 0

    def report(self) -> dict:
        from handover.bench.stats import summarize_us
        out = {"address": f"{self.address[0]}:{self.address[1]}", "period_ms": self.o.period_ms,
               "counters": dict(self.counters), "faults_in": self.faults_in.counts,
               "faults_out": self.faults_out.counts, "alarms": self.alarms,
               "events": self.events, "joints_deg": [round(float(v), 6) for v in self.q_exec],
               "io": {f"{t}:{i}": v for (t, i), v in sorted(self.io.items())}}
        if self.reply_latency_s:
            out["reply_latency"] = summarize_us(self.reply_latency_s, self.period_s)
        return out

    # --- main loop ---------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``stop()`` (SIGTERM / SIGINT) or ``duration_s`` elapses."""
        deadline = time.monotonic() + self.period_s
        end = None if duration_s is None else time.monotonic() + duration_s
        while self.running and (end is None or time.monotonic() < end):
            self._wait_until(deadline)
            self.cycle()
            deadline += self.period_s
            late = time.monotonic() - deadline
            if late > 0:                   # a whole period lost: count it, keep the grid
                skipped = int(late // self.period_s) + 1
                self.counters["overruns"] += skipped
                deadline += skipped * self.period_s

    def stop(self, *_: object) -> None:
        self.running = False

    def request_estop(self, *_: object) -> None:
        self.estop_requested = True

    def _wait_until(self, deadline: float) -> None:
        """Sleep in select() until the absolute deadline, serving packets as they come."""
        while True:
            now = time.monotonic()
            self._drain(now)               # what arrived while we were not scheduled
            self._deliver_due(now)
            if now >= deadline:
                return
            wake = min([deadline] + [d for d, _ in self.inbox] + [d for d, _ in self.outbox])
            select.select([self.sock], [], [], max(0.0, wake - now))

    def _drain(self, now: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:   # ICMP from a peer that went away
                continue
            self.inbox.extend(self.faults_in.apply((data, addr), now))

    def _deliver_due(self, now: float) -> None:
        if self.inbox:
            due = sorted((x for x in self.inbox if x[0] <= now), key=lambda x: x[0])
            if due:
                self.inbox = [x for x in self.inbox if x[0] > now]
                for _, (data, addr) in due:
                    self.handle(data, addr, now)
        if self.outbox:
            due = sorted((x for x in self.outbox if x[0] <= now), key=lambda x: x[0])
            if due:
                self.outbox = [x for x in self.outbox if x[0] > now]
                for _, (data, addr) in due:
                    self._sendto(data, addr)

    def _sendto(self, data: bytes, addr: tuple) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:
            self.event("send_failed", f"{addr}: {exc}")

    def send(self, data: bytes, addr: tuple, *, inject: bool = True) -> None:
        if not inject:
            self._sendto(data, addr)
            return
        for due, item in self.faults_out.apply((data, addr), time.monotonic()):
            if due <= time.monotonic():
                self._sendto(*item)
            else:
                self.outbox.append((due, item))

    # --- packets in --------------------------------------------------------------------

    def handle(self, data: bytes, addr: tuple, now: float) -> None:
        """One datagram from anyone."""
        kind = codec.peek_type(data)
        handlers = {
            (codec.START_SIZE, PacketType.START): self._on_start,
            (codec.START_SIZE, PacketType.START_B): self._on_start,
            (codec.START_SIZE, PacketType.STOP): self._on_stop,
            (codec.THRESHOLD_REQUEST_SIZE, PacketType.THRESHOLD): self._on_threshold,
            (codec.COMMAND_SIZE, PacketType.COMMAND): self._on_command_a,
            (codec.COMMAND_B_SIZE, PacketType.COMMAND_B): self._on_command_b,
            (codec.CAPABILITY_SIZE, PacketType.CAPABILITY_GET): self._on_capability,
            (codec.CAPABILITY_SIZE, PacketType.CAPABILITY_SET): self._on_capability,
        }
        handler = handlers.get((len(data), kind))
        if handler is not None:
            try:
                handler(data, addr, now)
            except codec.MalformedPacket as exc:
                self.counters["malformed"] += 1
                self.event("malformed", str(exc))
            return
        known = {int(t) for t in PacketType}
        if kind is None or kind in known:
            self.counters["malformed"] += 1
            self.event("malformed", f"{len(data)} bytes of type {kind} from {addr}")
            return
        self.counters["unknown_packets"] += 1
        self.alarm("HOST-380", f"unknown packet type {kind} from {addr[0]}:{addr[1]}",
                   stops_motion=False)

    def _on_start(self, data: bytes, addr: tuple, now: float) -> None:
        start = codec.decode_start(data)
        s = self.session
        if s is not None:
            if addr != s.peer:
                self.counters["foreign_packets"] += 1
                self.alarm("HOST-380", f"Start from {addr[0]}:{addr[1]} while streaming to "
                           f"{s.peer[0]}:{s.peer[1]}; no status for it", stops_motion=False)
            else:
                self.event("restart_ignored", "Start during a session from the same peer")
            return
        usable = self.o.usable_version_b if start.gen_b else self.o.usable_version
        if start.version > usable or start.version < 1:
            self.alarm("HOST-VERSION", f"Start version {start.version} outside 1.."
                       f"$STMO.$USABLE_VER={usable} (alarm code unconfirmed); no status",
                       stops_motion=False)
            return
        self.session = _Session(addr, start.gen_b, start.version)
        if self.estop_stage == 0:
            self.alarmed = False          # a new session starts after an alarm reset
        self.counters["sessions"] += 1
        self.history.reset(self.q_exec)
        self.event("start", f"{'Gen B' if start.gen_b else 'Gen A'} v{start.version} "
                   f"session with {addr[0]}:{addr[1]}")

    def _on_stop(self, data: bytes, addr: tuple, now: float) -> None:
        codec.decode_stop(data)
        s = self.session
        if s is None:
            self.counters["stops_without_session"] += 1
            return
        if addr != s.peer:
            self.counters["foreign_packets"] += 1
            return
        if s.finished or s.first_seq is None:
            self.counters["clean_stops"] += 1
            self.event("stop", "clean stop" if s.finished else "stop before any motion")
        else:
            self.counters["unclean_stops"] += 1
            self.event("unclean_stop", "Stop without last_data: motion cut at seq "
                       f"{s.last_executed}")
        self.counters["unanswered_statuses"] += len(s.sent_at)
        self.session = None

    def _on_threshold(self, data: bytes, addr: tuple, now: float) -> None:
        req = codec.decode_threshold_request(data)
        s = self.session
        if s is not None and s.ready and not self.o.thresholds_at_ibgn:
            self.counters["thresholds_withheld"] += 1
            return
        if not (1 <= req.axis <= codec.AXES and req.kind in (0, 1, 2)):
            raise codec.MalformedPacket(f"threshold request axis {req.axis} kind {req.kind}")
        if req.axis <= self.o.tables.axes:
            reply = self.o.tables.response(req.axis, req.kind, interval=self.o.period_ms)
        else:                              # no extended axes on this robot
            reply = codec.ThresholdResponse(axis=req.axis, kind=req.kind,
                                            vmax_mm_s=int(self.o.tables.vmax_mm_s),
                                            interval=self.o.period_ms,
                                            no_payload=(0.0,) * 20, max_payload=(0.0,) * 20)
        self.counters["threshold_replies"] += 1
        self.send(codec.encode_threshold_response(reply), addr, inject=False)

    def _on_capability(self, data: bytes, addr: tuple, now: float) -> None:
        codec.decode_capability(data)
        self.counters["capability_replies"] += 1
        reply = codec.Capability(type=PacketType.CAPABILITY_GET, sampling_rate_ms=self.o.period_ms,
                                 start_move=self.o.emulator.buffer_cycles,
                                 available_version=self.o.usable_version_b)
        self.send(codec.encode_capability(reply), addr, inject=False)

    def _on_command_a(self, data: bytes, addr: tuple, now: float) -> None:
        c = codec.decode_command(data)
        s = self._command_session(addr, gen_b=False, now=now, seq=c.seq)
        if s is None:
            return
        s.read_io = (c.rd_io_type, c.rd_io_index, c.rd_io_mask)
        self._write_io(c.wr_io_type, c.wr_io_index, c.wr_io_mask, c.wr_io_value)
        if c.data_style != codec.DataStyle.JOINT:
            self.alarm("MOTN-156", f"data_style {c.data_style} differs from the program's "
                       "joint format")
            return
        self._accept_motion(s, c.seq, np.array(c.positions[:6], dtype=float), c.last_data)

    def _on_command_b(self, data: bytes, addr: tuple, now: float) -> None:
        c = codec.decode_command_b(data)
        s = self._command_session(addr, gen_b=True, now=now, seq=c.seq)
        if s is None:
            return
        if c.data_style != codec.GEN_B_DATA_STYLE_JOINT:
            self.event("dataStyle", f"offset-14 field 0x{c.data_style:04X}: joints read as "
                       "XYZWPR, E-stop")
            self.estop_requested = True
            return
        if c.motion:
            self._accept_motion(s, c.seq, np.array(c.positions[:6], dtype=float), c.last_data)

    def _command_session(self, addr: tuple, *, gen_b: bool, now: float,
                         seq: int) -> _Session | None:
        """The session this command belongs to, or None (counted) if it must be ignored."""
        s = self.session
        if s is None or addr != s.peer:
            self.counters["foreign_packets"] += 1
            return None
        if s.gen_b != gen_b:
            self.counters["malformed"] += 1
            self.event("malformed", "command of the other protocol generation")
            return None
        self.counters["commands_received"] += 1
        sent = s.sent_at.pop(seq, None)
        if sent is not None:
            self.reply_latency_s.append(now - sent)
        if s.finished or s.last_data_seen:
            self.counters["ignored_after_last"] += 1
            return None
        if self.alarmed or self.estop_stage or (s.left_ibgn and not s.ready):
            self.counters["ignored_stopped"] += 1
            return None
        if not s.ready:
            self.counters["ignored_not_ready"] += 1
            return None
        return s

    def _write_io(self, io_type: int, index: int, mask: int, value: int) -> None:
        if io_type == 0 or mask == 0:
            return
        for bit in range(16):
            if mask & (1 << bit):
                self.io[(io_type, index + bit)] = bool(value & (1 << bit))

    def _read_io(self, io_type: int, index: int, mask: int) -> int:
        value = 0
        for bit in range(16):
            if mask & (1 << bit) and self.io.get((io_type, index + bit), False):
                value |= 1 << bit
        return value

    def _accept_motion(self, s: _Session, seq: int, q: np.ndarray, last: bool) -> None:
        if not np.all(np.isfinite(q)):
            self.alarm("MOTN-625", f"abnormal position at seq {seq}: {q.tolist()}")
            return
        out = (q < AXIS_RANGE_DEG[:, 0]) | (q > AXIS_RANGE_DEG[:, 1])
        if out.any():
            axis = int(np.argmax(out))
            self.alarm("MOTN-625", f"abnormal position J{axis + 1} = {q[axis]:.3f} deg outside "
                       f"{AXIS_RANGE_DEG[axis, 0]:.0f}..{AXIS_RANGE_DEG[axis, 1]:.0f}")
            return
        if seq > s.seq:
            self.counters["ahead"] += 1
            self.event("seq_ahead", f"command seq {seq} ahead of status seq {s.seq}")
            return
        if s.first_seq is None:
            jump = float(np.max(np.abs(q - self.q_exec)))
            if jump > _JUMP_TOLERANCE_DEG:
                self.alarm("MOTN-720", f"first command {jump:.3f} deg away from the current "
                           f"position (tolerance {_JUMP_TOLERANCE_DEG} deg)")
                return
            s.first_seq, s.last_executed = seq, seq - 1
            s.command_received = True
        if seq <= s.last_executed:
            self.counters["late"] += 1
            return
        if seq in s.buffer:
            self.counters["duplicates"] += 1
        elif s.buffer and seq < max(s.buffer):
            self.counters["reordered"] += 1
        s.buffer[seq] = (q, last)
        if last:
            s.last_data_seen = True
        while len(s.buffer) > _PKT_STACK:
            self.counters["buffer_overflow"] += 1
            del s.buffer[min(s.buffer)]

    # --- one period --------------------------------------------------------------------

    def cycle(self) -> None:
        """One period: e-stop stages, IBGN, one command executed, servo, status out."""
        if self.estop_requested and self.estop_stage == 0:
            self.estop_requested = False
            self.estop_stage = 1            # in_error now, SYSRDY next period
            self.alarm("SRVO-001", "E-stop", stops_motion=False)
            self._halt()
        elif self.estop_stage in (1, 2):
            self.estop_stage += 1
            self.alarmed = True
        s = self.session
        if s is not None:
            s.seq += 1
            s.cycles += 1
            if not s.left_ibgn and not s.ready and s.cycles > self.o.emulator.ibgn_delay_cycles \
                    and not self.alarmed:
                s.ready = True
            self._step_motion(s)
        self._servo()
        if s is not None and self.session is s:
            self._send_status(s)

    def _step_motion(self, s: _Session) -> None:
        if s.coast_left > 0:
            self.q_exec = self.q_exec + s.coast_velocity * self.period_s
            s.coast_left -= 1
            if s.coast_left == 0:
                self.event("coast_stop", "hard stop after coasting; left IBGN, no alarm")
                s.ready = False
                s.left_ibgn = True
            return
        if s.first_seq is None or s.finished or not s.ready:
            return
        e = s.last_executed + 1
        if e + self.o.emulator.buffer_cycles > s.seq:
            return
        if e in s.buffer:
            q, last = s.buffer.pop(e)
        else:
            later = sorted(k for k in s.buffer if k > e)
            if not later:
                self._underflow(s, e)
                return
            q = self._bridge(e, later[:2], s)
            last = False
            self.counters["missed"] += 1
        s.last_executed = e
        self._execute(s, q)
        if last and not self.alarmed:
            s.finished = True
            s.ready = False
            s.left_ibgn = True
            s.buffer.clear()
            self.event("last_data", f"last_data at seq {e}: program left IBGN")

    def _bridge(self, e: int, later: list[int], s: _Session) -> np.ndarray:
        """Position for a missing seq e: the polynomial through the two executed positions
        before it and up to two buffered ones after it (assumed; FANUC does not document
        what fills a hole, and a straight line would itself break the jerk limit)."""
        recent = self.history.snapshot()
        xs = [-2.0, -1.0] + [float(k - e) for k in later]
        ys = [recent[1], recent[0]] + [s.buffer[k][0] for k in later]
        q = np.zeros_like(ys[0])
        for i, (xi, yi) in enumerate(zip(xs, ys)):
            weight = 1.0
            for j, xj in enumerate(xs):
                if j != i:
                    weight *= (0.0 - xj) / (xi - xj)
            q = q + weight * yi
        return q

    def _underflow(self, s: _Session, e: int) -> None:
        self.counters["underflows"] += 1
        if self.o.emulator.underflow == "alarm":
            self.alarm("MOTN-603", f"no command for seq {e}: buffer underflow")
            return
        v, _ = self.history.rates()
        s.coast_velocity = v
        s.coast_left = self.o.emulator.coast_cycles
        self.event("underflow", f"no command for seq {e}: coasting "
                   f"{self.o.emulator.coast_cycles} cycles")

    def _execute(self, s: _Session, q: np.ndarray) -> None:
        limits = self.o.tables.at(self.history.speed_mm_s(q),
                                  self.o.emulator.payload_kg / MAX_PAYLOAD_KG)[:, :6]
        violation = self.history.check(q, limits)
        if violation is not None:
            if s.gen_b:
                q = self._smoothed(q, limits)
                self.counters["smoothed"] += 1
            else:
                kind = _KIND_BY_NAME[violation.kind]
                self.alarm(_LIMIT_ALARMS[kind], violation.describe())
                return
        self.history.push(q)
        self.q_exec = q
        self.counters["commands_executed"] += 1

    def _smoothed(self, q: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """Gen B: follow the command with jerk, acceleration and velocity clipped."""
        dt = self.period_s
        v, a = self.history.rates()
        j = np.clip(self.history.derivatives(q)[2], -limits[2], limits[2])
        a_new = np.clip(a + j * dt, -limits[1], limits[1])
        v_new = np.clip(v + a_new * dt, -limits[0], limits[0])
        return self.q_exec + v_new * dt

    def _servo(self) -> None:
        self.lag_line.append(self.q_exec.copy())
        previous = self.q_reported
        self.q_reported = self.lag_line[0]
        speed = np.abs(self.q_reported - previous) / self.period_s
        self.in_motion = bool(np.any(speed > _MOVING_DEG_S))

    def _status_bits(self, s: _Session) -> int:
        bits = 0
        if s.ready:
            bits |= StatusBit.READY
        if s.command_received:
            bits |= StatusBit.COMMAND_RECEIVED
        if not self.alarmed and self.estop_stage < 2:
            bits |= StatusBit.SYSRDY
        if self.in_motion:
            bits |= StatusBit.IN_MOTION
        return bits

    def _send_status(self, s: _Session) -> None:
        ts = int(self.now_s() * 1000) // 2 * 2          # 2 ms resolution
        joints = tuple(float(v) for v in self.q_reported) + (0.0,) * 3
        cart = self._cartesian(self.q_reported)
        if s.gen_b:
            robot_status = RobotStatusB.TP_ENABLED if self.estop_stage == 0 else 0
            if self.estop_stage >= 1:
                robot_status |= RobotStatusB.IN_ERROR
            if self.estop_stage >= 3:
                robot_status |= RobotStatusB.E_STOPPED
            data = codec.encode_status_b(codec.StatusB(
                seq=s.seq, status=self._status_bits(s), robot_status=int(robot_status),
                contact_stop=0, time_stamp_ms=ts, cartesian=cart, joints=joints,
                current=codec.ZERO9, version=s.version))
        else:
            io_type, io_index, io_mask = s.read_io
            data = codec.encode_status(codec.Status(
                seq=s.seq, status=self._status_bits(s), time_stamp_ms=ts, cartesian=cart,
                joints=joints, current=codec.ZERO9, rd_io_type=io_type, rd_io_index=io_index,
                rd_io_mask=io_mask, rd_io_value=self._read_io(io_type, io_index, io_mask),
                version=s.version))
        if s.ready and s.first_seq is not None and not s.last_data_seen:
            s.sent_at[s.seq] = time.monotonic()      # a command must answer this status
            if len(s.sent_at) > 64:
                del s.sent_at[min(s.sent_at)]
                self.counters["unanswered_statuses"] += 1
        self.counters["statuses_sent"] += 1
        self.send(data, s.peer)

    @staticmethod
    def _cartesian(q_deg: np.ndarray) -> tuple[float, ...]:
        """Flange X, Y, Z (mm) and W, P, R (deg, fixed-axis XYZ) from the DH model."""
        pos, rot = flange_pose(fanuc_to_urdf(np.deg2rad(q_deg)))
        w = math.atan2(rot[2, 1], rot[2, 2])
        p = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
        r = math.atan2(rot[1, 0], rot[0, 0])
        return (*(pos * 1000.0).tolist(), *np.rad2deg([w, p, r]).tolist(), 0.0, 0.0, 0.0)


# --- command line ------------------------------------------------------------------------

def _probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value} is outside [0, 1]")
    return value


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"'{text}' is not HOST:PORT with PORT in 0..65535")
    return host, int(port)


def _joints(text: str) -> np.ndarray:
    values = [float(v) for v in text.split(",")]
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError("six finite comma-separated angles (deg) expected")
    return np.array(values)


def _inputs(text: str) -> dict[int, bool]:
    out = {}
    for item in filter(None, text.split(",")):
        index, _, value = item.partition("=")
        out[int(index)] = value.strip() in ("1", "on", "true")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``handover sim-robot fanuc``."""
    parser.add_argument("--address", type=_address, default=("127.0.0.1", codec.PORT),
                        help="HOST:PORT to serve on (default 127.0.0.1:60015; port 0 = any)")
    parser.add_argument("--period-ms", type=int, choices=(4, 8), default=None,
                        help="status period ($STMO.$COM_INT), default 8")
    parser.add_argument("--profile", help="robot profile TOML: [fanuc] period and [fanuc.emulator]")
    parser.add_argument("--servo-lag-ms", type=float, help="command-to-feedback servo lag")
    parser.add_argument("--buffer-cycles", type=int, help="periods between status and execution")
    parser.add_argument("--underflow", choices=UNDERFLOW_MODES,
                        help="buffer underflow: MOTN-603 alarm, or coast then stop")
    parser.add_argument("--coast-cycles", type=int, help="coast length in coast mode")
    parser.add_argument("--payload-kg", type=float, help="payload the limit tables are read at")
    parser.add_argument("--ibgn-delay-cycles", type=int,
                        help="periods from Start until the TP program waits at IBGN start")
    parser.add_argument("--usable-version", type=int, default=1, help="$STMO.$USABLE_VER")
    parser.add_argument("--no-thresholds-at-ibgn", action="store_true",
                        help="do not answer threshold requests while waiting at IBGN start")
    parser.add_argument("--initial-joints-deg", type=_joints, help="J1..J6 at power-up (deg)")
    parser.add_argument("--digital-input", type=_inputs, default={},
                        help="DI states at power-up, e.g. 1=1,3=1")
    for name, what in (("drop", "drop"), ("duplicate", "duplicate"), ("reorder", "reorder")):
        parser.add_argument(f"--{name}", type=_probability, default=0.0,
                            help=f"probability to {what} each packet (both directions)")
    parser.add_argument("--delay-prob", type=_probability, default=0.0,
                        help="probability to delay each packet (both directions)")
    parser.add_argument("--delay-ms", type=float, default=20.0, help="injected delay")
    parser.add_argument("--seed", type=int, default=0, help="fault-injection seed")
    parser.add_argument("--duration-s", type=float, help="exit after this long")
    parser.add_argument("--report", help="write counters and the alarm log as JSON on exit")
    parser.add_argument("--ready-file", help="write HOST:PORT here once the socket is bound")


def options_from_args(args: argparse.Namespace) -> EmulatorOptions:
    emulator, period_ms = EmulatorConfig(), 8
    if args.profile:
        cfg = load_fanuc_config(args.profile)
        emulator, period_ms = cfg.emulator, cfg.period_ms
    overrides = {k: getattr(args, k) for k in ("servo_lag_ms", "buffer_cycles", "underflow",
                                                "coast_cycles", "payload_kg",
                                                "ibgn_delay_cycles")
                 if getattr(args, k) is not None}
    emulator = msgspec.structs.replace(emulator, **overrides)
    try:
        emulator.validate()
    except ConfigError as exc:
        raise ValidationError(f"--{exc.field.replace('_', '-')}: {exc}", field=exc.field) from exc
    faults = dict(drop=args.drop, duplicate=args.duplicate, reorder=args.reorder,
                  delay_prob=args.delay_prob, delay_s=args.delay_ms / 1000.0)
    return EmulatorOptions(host=args.address[0], port=args.address[1],
                           period_ms=args.period_ms or period_ms, emulator=emulator,
                           usable_version=args.usable_version,
                           thresholds_at_ibgn=not args.no_thresholds_at_ibgn,
                           initial_joints_deg=args.initial_joints_deg,
                           digital_inputs=args.digital_input, faults_in=faults,
                           faults_out=dict(faults), seed=args.seed)


def main(args: argparse.Namespace) -> int:
    """Run the emulator until SIGTERM / SIGINT (or ``--duration-s``); 0 on a clean exit."""
    emu = ControllerEmulator(options_from_args(args))
    signal.signal(signal.SIGTERM, emu.stop)
    signal.signal(signal.SIGINT, emu.stop)
    signal.signal(signal.SIGUSR1, emu.request_estop)
    if args.ready_file:
        tmp = args.ready_file + ".tmp"
        with open(tmp, "w", encoding="ascii") as f:
            f.write(f"{emu.address[0]}:{emu.address[1]}\n")
        os.replace(tmp, args.ready_file)
    try:
        emu.run(args.duration_s)
    finally:
        emu.sock.close()
        if args.report:
            with open(args.report, "w", encoding="utf-8") as f:
                json.dump(emu.report(), f, indent=2)
    return 0
