"""``handover record``: record one robot's traffic (state, goals, human, events, task) to MCAP."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

NAME = "record"
HELP = "record every state, goal, human frame and event of a robot to an MCAP file"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", required=True, help="robot name on Zenoh (profile [robot] name)")
    parser.add_argument("--out", default="handover.mcap", help="MCAP file to write")
    parser.add_argument("--seconds", type=float, default=None,
                        help="stop after this long (default: until Ctrl-C or SIGTERM)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable; default tcp/127.0.0.1:7447)")


def _metadata(client) -> dict[str, str]:
    """Robot id and margin from the daemon's config, so the plots need no flags."""
    from handover.clients import NoServerError, RequestRefused, RequestTimeout

    try:
        profile = client.config().profile
    except (NoServerError, RequestRefused, RequestTimeout):
        return {}
    return {"robot_id": str(profile["robot"]["id"]),
            "margin_m": str(profile.get("safety", {}).get("margin_m", ""))}


def run(args: argparse.Namespace) -> int:
    from handover.clients import Connection, HandoverClient
    from handover.record.live import LiveRecorder

    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with HandoverClient(args.robot, Connection.from_env(tuple(args.connect or ()))) as client:
        with LiveRecorder(client.session, args.robot, args.out, _metadata(client)) as recorder:
            start = time.monotonic()
            try:
                while not done.wait(0.5):
                    elapsed = time.monotonic() - start
                    print(f"\rrecording {args.robot} -> {args.out}: {recorder.count} messages, "
                          f"{elapsed:.0f} s", end="", file=sys.stderr, flush=True)
                    if args.seconds is not None and elapsed >= args.seconds:
                        break
            except KeyboardInterrupt:
                pass
        print(f"\nwrote {recorder.count} messages to {args.out}"
              + (f" ({recorder.undecodable} undecodable samples skipped)" if recorder.undecodable else ""),
              file=sys.stderr)
    return 0
