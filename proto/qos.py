"""How each stream is published over Zenoh: its congestion control and priority.

Zenoh keeps one transmission queue per priority on every link. The robot state (125 Hz
from the FANUC) and the human frames (30 Hz) are the bulk of the traffic, and they are
published with ``DROP``: when a subscriber falls behind them, a recorder writing MCAP on a
loaded machine for one, its link's queue fills and the router drops samples rather than
stall the daemon. Only newest-wins streams may be lost that way. A goal, an event or a
phase change published at the same priority would be dropped with them. Each of those
has a higher priority, so its queue is never filled by the bulk. Goals and the planner's
reports stay ``DROP`` all the same: an observer that stopped reading must not stall the
planner, nor the daemon that routes them to it. The daemon's events keep ``BLOCK``: they
are rare, and each of them matters to everyone listening.

Measured with ``handover bench qos`` (tests/test_proto_qos.py runs it): through a
routing peer on loopback, 10 000 states of 800 bytes at about 2 kHz to a subscriber that
needs 3 ms per state, which got 6 054-6 146 of them. A goal published at the state
stream's QoS arrived 59-61 times in 100; at the shipped goal and phase-change QoS, 100
times in 100. (``BLOCK`` at the default priority did no better: 50 of 100, in one run of
the same flood by hand.)
"""

from __future__ import annotations

from typing import Any

__all__ = ["STREAMS", "publisher_qos"]

# stream -> (congestion control, priority), by name, so this module imports no Zenoh
STREAMS: dict[str, tuple[str, str]] = {
    "state": ("DROP", "DATA"),                  # newest wins; 125 Hz / 30 Hz
    "human": ("DROP", "DATA"),                  # newest wins; 30 Hz
    "truth": ("DROP", "DATA"),                  # the simulated person's truth, for the judge
    "goal": ("DROP", "INTERACTIVE_HIGH"),       # a command to the controller
    "events": ("BLOCK", "INTERACTIVE_HIGH"),    # the daemon's faults, stops, transitions
    "task_events": ("DROP", "DATA_HIGH"),       # the planner's phase changes
    "adaptation": ("DROP", "DATA_HIGH"),        # one report per adapted goal
}


def publisher_qos(stream: str) -> dict[str, Any]:
    """Keyword arguments for ``Session.declare_publisher`` for ``stream`` (a key of
    ``STREAMS``)."""
    import zenoh

    congestion, priority = STREAMS[stream]
    return {"congestion_control": getattr(zenoh.CongestionControl, congestion),
            "priority": getattr(zenoh.Priority, priority)}
