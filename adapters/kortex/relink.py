"""Reopening a lost Kortex link in the background, so that a Stop reaches the arm as soon
as it can be reached again.

Why a thread: joint speeds persist on the Gen3 until replaced, so while the link is down
the arm may run its last command (whether its firmware stops it on a lost session is
UNCONFIRMED; the fake assumes it does not). The first thing a new link does is Stop, and
the sooner that happens the shorter the run. Waiting for an operator's ``reset`` left the
fake arm running 0.23-0.35 rad in a 2 s outage. But an attempt can block for a long
time: kortex_api's ``TCPTransport.connect`` takes no timeout, and a real network loss
shows as a SYN that is never answered. Inside the rt tick that would freeze the loop, and
with it the state stream and every other safety reaction, so the attempts run here, on
their own thread at normal (not real-time) priority, while the rt tick only polls.

A link that came back only stops the arm: the supervisor's FAULT stays latched, and
motion needs the operator's ``reset`` as before.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable

from handover.adapters.kortex.backend import (Feedback, KortexCommunicationError,
                                              KortexRobotError)

__all__ = ["LinkRestorer"]

log = logging.getLogger(__name__)


class LinkRestorer:
    """Calls ``attempt`` every ``interval_s`` from ``start()`` until it returns the new
    link's feedback, which ``take()`` hands over once. ``attempt`` raises while the arm
    cannot be reached, leaving the backend closed. ``abandon`` closes a link that came
    up after ``close()``: nobody is left to take it, and the arm must not keep a session
    (and its last speeds) that no tick drives."""

    def __init__(self, attempt: Callable[[], Feedback], interval_s: float,
                 abandon: Callable[[], None]) -> None:
        self._attempt = attempt
        self._abandon = abandon
        self.interval_s = float(interval_s)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._active = False         # attempts under way: no link yet, not closed
        self._feedback: Feedback | None = None
        self.attempts = 0            # failed attempts since start()
        self.last_error = ""

    @property
    def running(self) -> bool:
        """Attempts are under way (a link that came back ends them at once)."""
        with self._lock:
            return self._active

    def start(self) -> None:
        """Begin the attempts (a no-op while they run, or while a link that came back
        waits to be taken)."""
        with self._lock:
            if self._active or self._feedback is not None:   # running, or a link to take
                return
            self._active = True
            self._stop.clear()
            self._feedback, self.attempts, self.last_error = None, 0, ""
        self._thread = threading.Thread(target=self._run, name="kortex-relink", daemon=True)
        self._thread.start()

    def take(self) -> Feedback | None:
        """The feedback of the link that came back, once; None until then."""
        with self._lock:
            feedback, self._feedback = self._feedback, None
        return feedback

    def status(self) -> str:
        """What the attempts have met so far, for a refused reset or a log line."""
        if not self.running:
            return "no reconnect attempt running"
        tried = f"{self.attempts} attempt{'s' if self.attempts != 1 else ''} failed"
        last = f", the last: {self.last_error}" if self.last_error else ""
        return f"reconnecting every {self.interval_s:g} s ({tried}{last})"

    def close(self, timeout_s: float) -> bool:
        """Stop the attempts; True unless one is still in flight after ``timeout_s`` (it
        then closes its own link if it gets one: ``abandon``)."""
        self._stop.set()
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout_s)
        return not thread.is_alive()

    def _run(self) -> None:
        _leave_realtime()
        while not self._stop.is_set():
            try:
                feedback = self._attempt()
            except Exception as exc:  # noqa: BLE001 - whatever an attempt meets, try again
                self._failed(exc)
                self._stop.wait(self.interval_s)
                continue
            self._succeeded(feedback)
            return
        with self._lock:
            self._active = False

    def _failed(self, exc: Exception) -> None:
        self.attempts += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, (KortexCommunicationError, KortexRobotError)):
            log.exception("kortex reconnect attempt failed unexpectedly", exc_info=exc)
        elif self.attempts == 1:
            log.warning("kortex link still down: %s; retrying every %g s", self.last_error,
                        self.interval_s)

    def _succeeded(self, feedback: Feedback) -> None:
        with self._lock:
            self._active = False
            abandoned = self._stop.is_set()
            if not abandoned:
                self._feedback = feedback
        if abandoned:
            log.warning("kortex link back after shutdown: stopping the arm and closing it")
            try:
                self._abandon()
            except Exception:  # noqa: BLE001 - the last word on a thread nobody joins
                log.exception("closing the kortex link that came back after shutdown")
            return
        log.warning("kortex link back after %d failed attempts; the arm was stopped",
                    self.attempts)


def _leave_realtime() -> None:
    """Run this thread at normal priority: it inherits the rt thread's SCHED_FIFO, and its
    work (sockets, protobuf, retries) must never compete with the tick."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
