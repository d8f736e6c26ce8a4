"""Injected compute spikes: the rt loop's overrun fault, for the reliability suite.

``HANDOVER_RT_INJECT_STALL="EVERY_TICKS:MILLISECONDS[:COUNT]"`` in the rt process's
environment makes every EVERY_TICKS-th tick take MILLISECONDS longer (after its work, so
the command of that tick leaves late, as it would behind a slow computation), COUNT times
at most (default: for ever). The daemon's rt child inherits the variable. It is a fault
injection, never a tuning knob: a loop started with it says so on stderr, and nothing in
the shipped configuration sets it.

Why an environment variable and not a profile key: a profile is what a lab deploys, and
no deployed robot should be one edit away from stalling its own control loop.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from handover.errors import ConfigError

__all__ = ["ENV", "StallInjection", "stall_from_env"]

ENV = "HANDOVER_RT_INJECT_STALL"


@dataclass
class StallInjection:
    """Every ``every_ticks``-th tick is ``stall_s`` longer, ``remaining`` times more."""

    every_ticks: int
    stall_s: float
    remaining: int | None = None
    injected: int = 0

    def after_tick(self, tick: int) -> None:
        """Call once per tick after its work: stall when it is this tick's turn."""
        if tick % self.every_ticks or self.remaining == 0:
            return
        end = time.monotonic() + self.stall_s
        while time.monotonic() < end:      # busy, like the computation it stands for
            pass
        self.injected += 1
        if self.remaining is not None:
            self.remaining -= 1

    def describe(self) -> str:
        count = "unbounded" if self.remaining is None else f"{self.remaining} times"
        return (f"FAULT INJECTION: every {self.every_ticks} ticks {self.stall_s * 1e3:g} ms "
                f"longer ({count}; {ENV})")


def stall_from_env(environ=os.environ) -> StallInjection | None:
    """The injection ``HANDOVER_RT_INJECT_STALL`` asks for, or None when it is not set."""
    text = environ.get(ENV, "").strip()
    if not text:
        return None
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        every, ms = int(parts[0]), float(parts[1])
        count = int(parts[2]) if len(parts) == 3 else None
    except ValueError:
        raise ConfigError(f"{ENV} = {text!r} is not EVERY_TICKS:MILLISECONDS[:COUNT]",
                          field=ENV) from None
    if every < 1 or not 0.0 < ms <= 1000.0 or (count is not None and count < 1):
        raise ConfigError(f"{ENV} = {text!r}: EVERY_TICKS >= 1, 0 < MILLISECONDS <= 1000, "
                          f"COUNT >= 1", field=ENV)
    return StallInjection(every, ms * 1e-3, count)
