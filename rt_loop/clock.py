"""Clocks for the rt loop: absolute-deadline sleeps on CLOCK_MONOTONIC, and a fake one.

Python has no ``time.clock_nanosleep``; ``time.sleep`` takes a *relative* duration, so a
preemption between reading the clock and sleeping shifts every later tick. The loop
therefore sleeps to absolute deadlines with libc ``clock_nanosleep(CLOCK_MONOTONIC,
TIMER_ABSTIME)`` through ctypes, with one preallocated ``timespec`` (no allocation per
sleep). ``time.monotonic()`` reads the same CLOCK_MONOTONIC, so deadlines and readings
agree, also across processes (the daemon's heartbeat times are comparable).

An optional final spin ends each sleep by polling the clock for the last ``spin_s``
seconds: lower wake latency for a whole core. Deployment may turn it on; tests and
2-core machines keep it off.
"""

from __future__ import annotations

import ctypes
import errno
import math
import time
from typing import Callable, Protocol

__all__ = ["Clock", "MonotonicClock", "FakeClock"]

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc = ctypes.CDLL(None, use_errno=True)
_libc.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                  ctypes.POINTER(_Timespec)]
_libc.clock_nanosleep.restype = ctypes.c_int


class Clock(Protocol):
    """What the loop needs from a clock: the time, and a sleep to an absolute deadline."""

    def now(self) -> float:
        """Seconds on the monotonic time line."""

    def sleep_until(self, deadline: float) -> float:
        """Sleep until ``deadline`` (same time line as ``now``); return the wake time."""


class MonotonicClock:
    """CLOCK_MONOTONIC with ``clock_nanosleep(TIMER_ABSTIME)`` and an optional final spin."""

    def __init__(self, spin_s: float = 0.0) -> None:
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ValueError(f"spin_s must be finite and >= 0, got {spin_s!r}")
        self.spin_s = spin_s
        self._ts = _Timespec()
        self._ts_ref = ctypes.byref(self._ts)

    now = staticmethod(time.monotonic)

    def sleep_until(self, deadline: float) -> float:
        wake_at = deadline - self.spin_s
        if wake_at > time.monotonic():
            sec = math.floor(wake_at)
            self._ts.tv_sec = sec
            self._ts.tv_nsec = int((wake_at - sec) * 1e9)
            # clock_nanosleep returns the error number itself (not -1 + errno);
            # EINTR (a signal) resumes the same absolute sleep.
            while _libc.clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ts_ref,
                                        None) == errno.EINTR:
                pass
        now = time.monotonic()
        while now < deadline:
            now = time.monotonic()
        return now


class FakeClock:
    """A clock that only moves when told: ``sleep_until`` jumps to the deadline.

    ``wake_latency`` (seconds, or a callable of the deadline) is added to every wake-up,
    and ``advance(dt)`` lets a fake pipeline spend compute time, so tests can produce
    overruns and late wake-ups deterministically.
    """

    def __init__(self, start: float = 1000.0,
                 wake_latency: float | Callable[[float], float] = 0.0) -> None:
        self.t = float(start)
        self.wake_latency = wake_latency
        self.sleeps = 0

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"a clock cannot go back (dt={dt!r})")
        self.t += dt

    def sleep_until(self, deadline: float) -> float:
        self.sleeps += 1
        latency = self.wake_latency(deadline) if callable(self.wake_latency) else \
            self.wake_latency
        self.t = max(self.t, deadline + latency)
        return self.t
