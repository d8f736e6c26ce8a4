"""Goals against a state flood: how many reach a subscriber that falls behind.

The daemon's role is played by a routing peer; a publisher client streams states with the
state stream's QoS (``proto.qos``) and, every ``--every`` states, one message at each QoS
under test; an observer client needs ``--observer-ms`` per state sample, as a recorder
writing MCAP on a loaded machine does. Once the flood ends the observer catches up, and
what it never got was dropped on its link. Real Zenoh sessions on loopback (multicast
off). The drops depend on how far the observer falls behind, so the figures are a
measurement: with the defaults, a goal at the bulk's QoS arrived 59-61 times in 100
(four runs), the shipped streams 100 of 100.

    handover bench qos --json [-- --states 10000 --observer-ms 3 --every 100]
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import TextIO

from handover.clients.connection import Connection, open_client_session
from handover.clients.system import free_tcp_port
from handover.daemon.profile import ZenohConfig
from handover.daemon.zenoh_session import open_session
from handover.proto.qos import STREAMS, publisher_qos

# what the flood carries beside the states: the shipped once-sent streams, and a goal
# published with the state stream's own QoS for comparison
_PROBES = {"goal": "goal", "task_events": "task_events", "goal_at_state_qos": "state"}


class _Observer:
    """Counts samples per key's last segment; sleeps on each state while not caught up."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.counts: dict[str, int] = {}
        self.catching_up = threading.Event()
        self._lock = threading.Lock()

    def __call__(self, sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "state" and not self.catching_up.is_set():
            time.sleep(self.delay_s)

    def settled(self, quiet_s: float = 0.5) -> dict[str, int]:
        """The counts once nothing more has arrived for ``quiet_s``."""
        while True:
            with self._lock:
                before = dict(self.counts)
            time.sleep(quiet_s)
            with self._lock:
                if self.counts == before:
                    return before


def _flood(args: argparse.Namespace, progress: TextIO | None) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # the daemon's session (a routing peer) and two client sessions, as the processes open them
    hub = open_session(ZenohConfig(), listen=[endpoint])
    publisher = open_client_session(Connection(connect=(endpoint,)))
    observer_session = open_client_session(Connection(connect=(endpoint,)))
    observer = _Observer(args.observer_ms / 1e3)
    sent = {"state": 0, **{probe: 0 for probe in _PROBES}}
    try:
        subscriber = observer_session.declare_subscriber("bench/**", observer)
        state = publisher.declare_publisher("bench/state", express=True,
                                            **publisher_qos("state"))
        probes = {name: publisher.declare_publisher(f"bench/{name}", **publisher_qos(stream))
                  for name, stream in _PROBES.items()}
        time.sleep(0.5)                  # routes in place before the flood
        payload, period = b"\0" * args.payload, 1.0 / args.rate_hz
        for i in range(1, args.states + 1):
            state.put(payload)
            if i % args.every == 0:
                for name, pub in probes.items():
                    pub.put(b"probe")
                    sent[name] += 1
            time.sleep(period)
            if progress is not None and i % 2000 == 0:
                print(f"  {i}/{args.states} states sent", file=progress)
        sent["state"] = args.states
        observer.catching_up.set()
        received = observer.settled()
        subscriber.undeclare()
    finally:
        observer.catching_up.set()
        for session in (observer_session, publisher, hub):
            session.close()
    return {name: {"qos": dict(zip(("congestion_control", "priority"),
                                   STREAMS[_PROBES.get(name, "state")])),
                   "sent": sent[name], "received": received.get(name, 0)}
            for name in sent}


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="handover bench qos")
    parser.add_argument("--states", type=int, default=10000)
    parser.add_argument("--payload", type=int, default=800, help="bytes per state sample")
    parser.add_argument("--rate-hz", type=float, default=2000.0, help="state put rate (paced)")
    parser.add_argument("--every", type=int, default=100, help="states between probes")
    parser.add_argument("--observer-ms", type=float, default=3.0,
                        help="the observer's time per state sample")
    args = parser.parse_args(argv)
    if progress is not None:
        print(f"qos: {args.states} states of {args.payload} B, observer at "
              f"{args.observer_ms} ms per state", file=progress)
    return {"config": vars(args), "streams": _flood(args, progress)}
