"""The shared-memory bridge between the daemon and the rt process.

One ``multiprocessing.shared_memory`` block holds fixed-size numpy records; nothing is
allocated per access and neither side ever waits for the other:

- *Latest-value slots* with a seqlock (Linux kernel style): the single writer makes the
  sequence number odd, writes, makes it even again; a reader copies the record between
  two reads of the sequence number and accepts the copy only if both are equal and even.
  A reader that keeps losing the race (``retries`` times) keeps its last good copy and
  counts a torn read — the try-lock semantics of ros2_control's ``RealtimeBuffer``.
  Slots: ``goal``, ``human``, ``command`` (daemon -> rt), ``state`` (rt -> daemon) and a
  heartbeat each way (``daemon_heartbeat``: the daemon's monotonic time;
  ``rt_heartbeat``: the rt tick count).
- An *event ring* (rt -> daemon), single producer / single consumer: ``try_push`` never
  blocks and counts what it had to drop when the ring is full.

Ordering: stores are issued in program order (numpy assignments are plain memory
stores), which x86-64's TSO memory model keeps visible in that order to the other
process; that is what the seqlock and the ring rely on.

Commands travel in a latest-value slot too; the rt side acknowledges the last command
counter it handled in ``state.command_ack``, and the daemon should not overwrite a
command before it is acknowledged (or a short timeout passed), so that an ESTOP cannot
be overtaken unseen by a later command.
"""

from __future__ import annotations

import enum
import struct
from multiprocessing import resource_tracker, shared_memory
from typing import NamedTuple

import numpy as np

from handover.errors import CommunicationError

__all__ = ["Bridge", "SeqlockSlot", "EventRing", "Event", "Lifecycle", "Motion", "Verb",
           "GripperState", "EventKind", "TEXT_BYTES", "STATE_TIMING", "PACKET_COUNTERS"]

_MAGIC = 0x48414E444F564552  # "HANDOVER"
_LAYOUT_VERSION = 4  # 2: command ``arg`` (the gripper verb), state ``gripper``
# 3: contact mode: goal ``contact``, human ``contact`` (per capsule), state
#    ``contact`` / ``contact_distance`` / ``body_distance``
# 4: state ``foreign_packets`` / ``malformed_packets`` / ``missed_statuses`` /
#    ``stale_statuses`` (the robot link's packet counters)
_HEADER = struct.Struct("<QIIII4x")  # magic, version, nq, max_human_capsules, ring capacity
TEXT_BYTES = 96


class Lifecycle(enum.IntEnum):
    """Lifecycle of the rt process (ros2_control's states, as seen by the daemon)."""

    STARTING = 0     # process up, robot not connected yet
    ACTIVE = 1       # robot connected, loop ticking: ready
    STOPPING = 2     # bringing the robot to rest before exiting
    FINALIZED = 3    # robot at rest and released; the process is exiting
    ERROR = 4        # start-up failed or the robot link broke; see the events


class Motion(enum.IntEnum):
    IDLE = 0
    MOVING = 1
    PROTECTIVE_STOP = 2
    ESTOPPED = 3
    FAULT = 4


class Verb(enum.IntEnum):
    """A command's verb; ``arg`` carries its argument (GRIPPER: 1.0 close, 0.0 open)."""

    NONE = 0
    STOP = 1
    ESTOP = 2
    RESET = 3
    GRIPPER = 4


class GripperState(enum.IntEnum):
    """The gripper as last acknowledged by the robot (state slot field ``gripper``)."""

    UNKNOWN = -1    # never commanded, or the robot has not confirmed the last command yet
    OPEN = 0
    CLOSED = 1


class EventKind(enum.IntEnum):
    ALARM = 1
    FAULT = 2
    PROTECTIVE_STOP = 3
    RESUMED = 4
    GOAL_REACHED = 5
    ESTOP = 6
    RESET = 7
    STARTED = 8
    STOPPED = 9
    REJECTED = 10


def goal_dtype(nq: int) -> np.dtype:
    return np.dtype([("goal_id", "<i8"), ("t_mono", "<f8"), ("q", "<f8", (nq,)),
                     ("speed_scale", "<f8"), ("contact", "?")], align=True)


def human_dtype(max_capsules: int) -> np.dtype:
    return np.dtype([("t_capture_mono", "<f8"), ("n", "<i8"),
                     ("segments", "<f8", (max_capsules, 2, 3)),
                     ("radii", "<f8", (max_capsules,)),
                     ("contact", "?", (max_capsules,))],
                    align=True)


COMMAND_DTYPE = np.dtype([("counter", "<i8"), ("verb", "<i8"), ("t_mono", "<f8"),
                          ("arg", "<f8")], align=True)
DAEMON_HEARTBEAT_DTYPE = np.dtype([("t_mono", "<f8"), ("pid", "<i8")], align=True)
RT_HEARTBEAT_DTYPE = np.dtype([("ticks", "<i8"), ("t_mono", "<f8"), ("pid", "<i8")],
                              align=True)
_STATE_COUNTERS = ("ticks", "overruns", "missed_deadlines", "missed_replies", "torn_reads",
                   "rejected_commands", "events_dropped")
# the robot link's packet counters (TickOutputs: FANUC Stream Motion; 0 on Kinova)
PACKET_COUNTERS = ("foreign_packets", "malformed_packets", "missed_statuses",
                   "stale_statuses")
STATE_TIMING = ("wake_p50_us", "wake_p99_us", "wake_p999_us", "wake_max_us",
                "compute_p50_us", "compute_p99_us", "compute_p999_us", "compute_max_us",
                "reply_p50_us", "reply_p99_us", "reply_p999_us", "reply_max_us")


def state_dtype(nq: int) -> np.dtype:
    fields = [("t_mono", "<f8"), ("q", "<f8", (nq,)), ("dq", "<f8", (nq,)),
              ("ddq", "<f8", (nq,)), ("lifecycle", "<i8"), ("motion", "<i8"),
              ("min_distance", "<f8"), ("active_constraints", "<i8"),
              ("human_age_s", "<f8"), ("goal_id", "<i8"), ("goal_reached", "<i8"),
              ("command_ack", "<i8"), ("fault_code", "<i8"),
              ("sched_fifo", "<i8"), ("memory_locked", "<i8"), ("gripper", "<i8"),
              ("contact", "<i8"), ("contact_distance", "<f8"), ("body_distance", "<f8")]
    fields += [(name, "<i8") for name in _STATE_COUNTERS + PACKET_COUNTERS]
    fields += [(name, "<f8") for name in STATE_TIMING]
    return np.dtype(fields, align=True)


EVENT_DTYPE = np.dtype([("t_mono", "<f8"), ("kind", "<i4"), ("code", "<i4"),
                        ("text", f"S{TEXT_BYTES}")], align=True)


def _aligned(n: int) -> int:
    return (n + 63) & ~63  # one cache line per slot: no false sharing between writers


class SeqlockSlot:
    """One latest-value record in shared memory, one writer, any number of readers.

    Writer: ``write(field=value, ...)``, or ``rec = begin_write()`` ... ``end_write()``
    to fill fields in place without building a dict. Reader: ``read()`` then ``value``
    (the reader's private copy, a 0-d structured array); ``version`` counts completed
    writes seen, so a reader can tell new data from old.
    """

    def __init__(self, buf: memoryview, offset: int, dtype: np.dtype, name: str) -> None:
        self.name = name
        self.dtype = dtype
        self._seq = np.ndarray((), dtype="<u8", buffer=buf, offset=offset)
        self._shared = np.ndarray((), dtype=dtype, buffer=buf, offset=offset + 8)
        self._scratch = np.zeros((), dtype=dtype)
        self.value = np.zeros((), dtype=dtype)
        self.version = 0
        self.torn_reads = 0

    @staticmethod
    def size(dtype: np.dtype) -> int:
        return _aligned(8 + dtype.itemsize)

    def begin_write(self) -> np.ndarray:
        self._seq[()] = self._seq[()] + 1
        return self._shared

    def end_write(self) -> None:
        self._seq[()] = self._seq[()] + 1

    def write(self, **fields) -> None:
        unknown = set(fields) - set(self.dtype.names)
        if unknown:
            raise KeyError(f"slot '{self.name}' has no field(s) {sorted(unknown)}; "
                           f"fields: {list(self.dtype.names)}")
        rec = self.begin_write()
        try:
            for key, val in fields.items():
                rec[key] = val
        finally:
            self.end_write()

    def read(self, retries: int = 3) -> bool:
        """Copy the record if a consistent copy can be had in ``retries`` attempts.

        Returns False (and counts a torn read) when the writer kept interfering; ``value``
        then still holds the last good copy.
        """
        for _ in range(retries):
            s1 = int(self._seq[()])
            if s1 & 1:
                continue
            self._scratch[()] = self._shared
            if int(self._seq[()]) == s1:
                self.value[()] = self._scratch
                self.version = s1 >> 1
                return True
        self.torn_reads += 1
        return False

    def snapshot(self) -> dict:
        """``read()`` then the fields as Python values / array copies (daemon side)."""
        self.read()
        return {name: (self.value[name].copy() if self.value[name].ndim else
                       self.value[name].item()) for name in self.dtype.names}


class Event(NamedTuple):
    t_mono: float
    kind: EventKind
    code: int
    text: str


class EventRing:
    """Fixed-size single-producer / single-consumer ring of ``Event`` records."""

    def __init__(self, buf: memoryview, offset: int, capacity: int) -> None:
        # head: written by the producer only; tail: by the consumer only; drops: producer.
        self._ctl = np.ndarray((3,), dtype="<u8", buffer=buf, offset=offset)
        self._records = np.ndarray((capacity,), dtype=EVENT_DTYPE, buffer=buf,
                                   offset=offset + 64)
        self.capacity = capacity

    @staticmethod
    def size(capacity: int) -> int:
        return _aligned(64 + capacity * EVENT_DTYPE.itemsize)

    @property
    def dropped(self) -> int:
        return int(self._ctl[2])

    def __len__(self) -> int:
        return int(self._ctl[0]) - int(self._ctl[1])

    def try_push(self, t_mono: float, kind: int, code: int = 0, text: str = "") -> bool:
        head = int(self._ctl[0])
        if head - int(self._ctl[1]) >= self.capacity:
            self._ctl[2] = self._ctl[2] + 1
            return False
        rec = self._records[head % self.capacity]
        rec["t_mono"] = t_mono
        rec["kind"] = kind
        rec["code"] = code
        rec["text"] = text.encode("utf-8", "replace")[:TEXT_BYTES]
        self._ctl[0] = head + 1
        return True

    def pop(self) -> Event | None:
        tail = int(self._ctl[1])
        if tail == int(self._ctl[0]):
            return None
        rec = self._records[tail % self.capacity]
        event = Event(float(rec["t_mono"]), EventKind(int(rec["kind"])), int(rec["code"]),
                      bytes(rec["text"]).decode("utf-8", "replace"))
        self._ctl[1] = tail + 1
        return event

    def drain(self, limit: int | None = None) -> list[Event]:
        out: list[Event] = []
        while limit is None or len(out) < limit:
            event = self.pop()
            if event is None:
                break
            out.append(event)
        return out


class Bridge:
    """The daemon <-> rt shared memory: slots ``goal``, ``human``, ``command``, ``state``,
    ``daemon_heartbeat``, ``rt_heartbeat`` and the ``events`` ring."""

    def __init__(self, shm: shared_memory.SharedMemory, nq: int, max_human_capsules: int,
                 event_capacity: int, owner: bool) -> None:
        self._shm = shm
        self.owner = owner
        self.nq = nq
        self.max_human_capsules = max_human_capsules
        buf = shm.buf
        offset = _aligned(_HEADER.size)
        slots = {}
        for name, dtype in self._slot_dtypes(nq, max_human_capsules).items():
            slots[name] = SeqlockSlot(buf, offset, dtype, name)
            offset += SeqlockSlot.size(dtype)
        self.goal: SeqlockSlot = slots["goal"]
        self.human: SeqlockSlot = slots["human"]
        self.command: SeqlockSlot = slots["command"]
        self.state: SeqlockSlot = slots["state"]
        self.daemon_heartbeat: SeqlockSlot = slots["daemon_heartbeat"]
        self.rt_heartbeat: SeqlockSlot = slots["rt_heartbeat"]
        self.events = EventRing(buf, offset, event_capacity)

    @staticmethod
    def _slot_dtypes(nq: int, max_human_capsules: int) -> dict[str, np.dtype]:
        return {"goal": goal_dtype(nq), "human": human_dtype(max_human_capsules),
                "command": COMMAND_DTYPE, "state": state_dtype(nq),
                "daemon_heartbeat": DAEMON_HEARTBEAT_DTYPE, "rt_heartbeat": RT_HEARTBEAT_DTYPE}

    @classmethod
    def _size(cls, nq: int, max_human_capsules: int, event_capacity: int) -> int:
        slots = sum(SeqlockSlot.size(d) for d in cls._slot_dtypes(nq, max_human_capsules).values())
        return _aligned(_HEADER.size) + slots + EventRing.size(event_capacity)

    @classmethod
    def create(cls, name: str | None, nq: int, max_human_capsules: int = 32,
               event_capacity: int = 256) -> Bridge:
        """Create the block (daemon side). ``name`` None picks a unique name (``.name``)."""
        if not (1 <= nq <= 16 and 1 <= max_human_capsules <= 256 and event_capacity >= 2):
            raise ValueError(f"bridge sizes out of range: nq={nq} (1..16), max_human_capsules="
                             f"{max_human_capsules} (1..256), event_capacity={event_capacity} (>=2)")
        shm = shared_memory.SharedMemory(name=name, create=True,
                                         size=cls._size(nq, max_human_capsules, event_capacity))
        shm.buf[:shm.size] = bytes(shm.size)
        _HEADER.pack_into(shm.buf, 0, _MAGIC, _LAYOUT_VERSION, nq, max_human_capsules,
                          event_capacity)
        return cls(shm, nq, max_human_capsules, event_capacity, owner=True)

    @classmethod
    def attach(cls, name: str, nq: int, max_human_capsules: int = 32) -> Bridge:
        """Map an existing block (rt side); the layout must match what the daemon made."""
        try:
            shm = shared_memory.SharedMemory(name=name, create=False)
        except FileNotFoundError as exc:
            raise CommunicationError(f"no shared-memory bridge named '{name}'") from exc
        # Python < 3.13 registers attached blocks with this process's resource tracker,
        # which would unlink the daemon's block when the rt process exits.
        resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001
        magic, version, got_nq, got_caps, capacity = _HEADER.unpack_from(shm.buf, 0)
        expected = (_MAGIC, _LAYOUT_VERSION, nq, max_human_capsules)
        if (magic, version, got_nq, got_caps) != expected:
            shm.close()
            raise CommunicationError(
                f"shared-memory bridge '{name}' has layout (version {version}, nq {got_nq}, "
                f"max_human_capsules {got_caps}); expected (version {_LAYOUT_VERSION}, "
                f"nq {nq}, max_human_capsules {max_human_capsules})")
        return cls(shm, nq, max_human_capsules, capacity, owner=False)

    @property
    def name(self) -> str:
        return self._shm.name

    def close(self) -> None:
        """Drop this process's mapping (views into it must not be used afterwards)."""
        for slot in (self.goal, self.human, self.command, self.state, self.daemon_heartbeat,
                     self.rt_heartbeat):
            slot._seq = slot._shared = None  # noqa: SLF001 - release the buffer exports
        self.events._ctl = self.events._records = None  # noqa: SLF001
        self._shm.close()

    def unlink(self) -> None:
        """Remove the block's name (daemon side, at shutdown)."""
        self._shm.unlink()
