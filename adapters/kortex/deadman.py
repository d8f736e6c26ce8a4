"""A client-side deadman for joint-speed control.

The Gen3 keeps executing the last ``SendJointSpeedsCommand`` until it is replaced or
stopped: ``duration`` is ignored, and a frozen client PC once drove an arm into a collision
at full speed (kortex.md "Safety": ros_kortex issues #159, #347). So every client backend
runs this watchdog: while a non-zero speed is commanded, the control loop must send again
within ``timeout_s``; otherwise ``on_stall`` runs (zero speeds and ``Stop()``), once.

The decision is ``check(now)``, a pure function of the clock, so tests drive it with a
manual clock; ``start()`` runs it on a daemon thread that polls at a quarter of the timeout.
Nothing in the standard library or our dependencies provides this watchdog.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["Deadman"]


class Deadman:
    """Watches the time since the last motion command and stops the arm when it grows.

    ``kick(moving)`` after every command sent: ``moving=False`` (all speeds zero or a
    Stop) disarms it, since nothing is left to stop. After a trip ``tripped`` stays True
    until ``acknowledge()``; ``trips`` counts the stops that reached the arm,
    ``stall_errors`` the attempts that failed (it keeps trying every poll).
    """

    def __init__(self, timeout_s: float, on_stall: Callable[[], None], *,
                 clock: Callable[[], float] = time.monotonic, name: str = "kortex-deadman"):
        if not timeout_s > 0:
            raise ValueError(f"deadman timeout must be > 0 s, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._on_stall = on_stall
        self._clock = clock
        self._name = name
        self._lock = threading.Lock()
        self._armed = False
        self._last_kick = 0.0
        self.tripped = False
        self.trips = 0
        self.stall_errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def kick(self, moving: bool, now: float | None = None) -> None:
        """Record that a command was sent; ``moving`` = any non-zero speed is now active."""
        with self._lock:
            self._armed = bool(moving)
            self._last_kick = self._clock() if now is None else now

    def acknowledge(self) -> None:
        """Clear the latched ``tripped`` flag (the owner has seen the stop)."""
        with self._lock:
            self.tripped = False

    def check(self, now: float | None = None) -> bool:
        """Trip if armed and silent for longer than the timeout; True if it tripped now."""
        now = self._clock() if now is None else now
        with self._lock:
            if not self._armed or now - self._last_kick <= self.timeout_s:
                return False
        try:
            self._on_stall()
        except Exception:  # noqa: BLE001 - the watchdog must survive a failed stop attempt
            self.stall_errors += 1     # still armed: tried again on the next poll
            return False
        with self._lock:
            self._armed = False
            self.tripped = True
            self.trips += 1
        return True

    # --- the thread ---------------------------------------------------------------------

    def start(self) -> None:
        """Run ``check`` every ``timeout_s / 4`` on a daemon thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = self.timeout_s / 4.0
        while not self._stop.wait(period):
            self.check()

    def close(self) -> None:
        """Stop the thread (the arm itself is stopped by the backend's ``close``)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)
