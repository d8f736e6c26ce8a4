"""Real-time set-up of the rt process, with an explicit policy and a report of what it got.

Python's stdlib has SCHED_FIFO and CPU affinity (``os``) but no mlockall or timer-slack
call, so those two go through libc with ctypes. The policy follows libfranka's
``RealtimeConfig``: under ENFORCE the rt process refuses to drive a robot unless it got
SCHED_FIFO *and* locked memory; under IGNORE (``--allow-non-rt``: emulator, tests, demo)
it runs anyway. Either way the caller gets a ``RealtimeReport`` saying exactly what was
obtained, which the daemon publishes in its status.

Call it last, right before the loop's first tick and after the robot adapter and the
models are built: the garbage collector is then frozen and disabled, so that the objects
built during set-up are moved out of the collector's reach and no collection pause can
land inside a tick.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
import platform

import msgspec

from handover.errors import RealtimeError
from handover.rt_loop.config import RealtimePolicy, RtConfig

__all__ = ["RealtimeReport", "setup_realtime", "freeze_gc", "release_gc",
           "realtime_kernel"]

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30

_libc = ctypes.CDLL(None, use_errno=True)
_libc.prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                        ctypes.c_ulong]
_libc.prctl.restype = ctypes.c_int
_libc.mlockall.argtypes = [ctypes.c_int]
_libc.mlockall.restype = ctypes.c_int


class RealtimeReport(msgspec.Struct, frozen=True, kw_only=True):
    """What the rt process obtained (not what it asked for).

    ``problems`` lists, in words, every request that was not granted and why.
    """

    policy: str
    realtime_kernel: bool
    sched_fifo: bool
    priority: int
    memory_locked: bool
    locked_kib: int
    cpu_affinity: tuple[int, ...]
    timer_slack_ns: int
    gc_frozen: bool
    problems: tuple[str, ...] = ()

    @property
    def realtime(self) -> bool:
        """True when the two hard requirements, SCHED_FIFO and locked memory, hold."""
        return self.sched_fifo and self.memory_locked

    def summary(self) -> str:
        """One line for logs: ``SCHED_FIFO 80, memory locked, cpu [1], slack 1 ns``."""
        sched = f"SCHED_FIFO {self.priority}" if self.sched_fifo else "SCHED_OTHER"
        mem = "memory locked" if self.memory_locked else "memory not locked"
        text = (f"{sched}, {mem}, cpu {list(self.cpu_affinity)}, slack {self.timer_slack_ns} ns, "
                f"{'RT' if self.realtime_kernel else 'non-RT'} kernel")
        return text + (f" ({'; '.join(self.problems)})" if self.problems else "")


def realtime_kernel() -> bool:
    """PREEMPT_RT kernel? ``/sys/kernel/realtime`` (as libfranka), else ``uname -v``."""
    try:
        with open("/sys/kernel/realtime", encoding="ascii") as f:
            return f.read().strip() == "1"
    except OSError:
        return "PREEMPT_RT" in platform.version()


def _set_timer_slack(ns: int, problems: list[str]) -> int:
    if _libc.prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0) != 0:
        problems.append(f"timer slack {ns} ns refused: {os.strerror(ctypes.get_errno())}")
    return int(_libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))


def _pin_cpu(cpu: int | None, problems: list[str]) -> tuple[int, ...]:
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError as exc:
            problems.append(f"cpu {cpu} affinity refused: {exc.strerror} "
                            f"(available {sorted(os.sched_getaffinity(0))})")
    return tuple(sorted(os.sched_getaffinity(0)))


def _locked_kib() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _lock_memory(wanted: bool, problems: list[str]) -> bool:
    if not wanted:
        problems.append("memory locking not requested (rt.lock_memory = false)")
        return False
    if _libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        hint = " (raise LimitMEMLOCK / grant CAP_IPC_LOCK)" if err in (errno.ENOMEM,
                                                                       errno.EPERM) else ""
        problems.append(f"mlockall refused: {os.strerror(err)}{hint}")
        return False
    return True


def _set_fifo(priority: int, problems: list[str]) -> None:
    if priority <= 0:
        problems.append("SCHED_FIFO not requested (rt.priority = 0)")
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        problems.append(f"SCHED_FIFO {priority} refused: {exc.strerror} "
                        "(raise LimitRTPRIO / grant CAP_SYS_NICE)")


def setup_realtime(config: RtConfig, *, allow_non_rt: bool,
                   gc_off: bool = True) -> RealtimeReport:
    """Apply timer slack, CPU pinning, mlockall and SCHED_FIFO to the calling process.

    Call it in the rt process before it starts other threads (they inherit the policy).
    ``allow_non_rt`` forces the IGNORE policy whatever the profile says; ``gc_off``
    freezes and disables the garbage collector (``freeze_gc``). Raises
    ``RealtimeError`` (with the report as ``.report``) under ENFORCE when SCHED_FIFO or
    locked memory was not obtained.
    """
    policy = RealtimePolicy.IGNORE if allow_non_rt else config.policy
    problems: list[str] = []
    slack = _set_timer_slack(config.timer_slack_ns, problems)
    affinity = _pin_cpu(config.cpu, problems)
    locked = _lock_memory(config.lock_memory, problems)
    _set_fifo(config.priority, problems)
    fifo = os.sched_getscheduler(0) == os.SCHED_FIFO
    if gc_off:
        freeze_gc()
    report = RealtimeReport(
        policy=policy, realtime_kernel=realtime_kernel(), sched_fifo=fifo,
        priority=os.sched_getparam(0).sched_priority if fifo else 0,
        memory_locked=locked, locked_kib=_locked_kib(), cpu_affinity=affinity,
        timer_slack_ns=slack, gc_frozen=gc.isenabled() is False, problems=tuple(problems))
    if policy == RealtimePolicy.ENFORCE and not report.realtime:
        error = RealtimeError(
            "refusing to drive the robot without real-time capabilities: "
            f"{report.summary()}; pass --allow-non-rt (emulator, tests) or set "
            "rt.policy = \"ignore\" to run anyway")
        error.report = report
        raise error
    return report


def freeze_gc() -> None:
    """Collect once, move every live object to the permanent generation, stop the GC.

    After this no automatic collection runs; the loop allocates little, and what it does
    allocate (floats, small tuples) is freed by reference counting.
    """
    gc.collect()
    gc.freeze()
    gc.disable()


def release_gc() -> None:
    """Undo ``freeze_gc`` (tests, and the shutdown path after the robot is at rest)."""
    gc.unfreeze()
    gc.enable()
