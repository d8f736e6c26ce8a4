"""``handover planner``: the task level of one robot (handover state machine, g(), f())."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

NAME = "planner"
HELP = "run the handover planner of one robot: intention, grab, deliver (g, f), return, home"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True,
                        help="robot profile: a TOML file or a shipped id (its [robot] and [task])")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint of the daemon (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--method", choices=("fast", "lab"), default=None,
                        help="f() solver, overriding [task.adaptation] method")


def run(args: argparse.Namespace) -> int:
    import msgspec

    from handover.clients.connection import Connection, open_client_session
    from handover.daemon.goals import GoalChecker
    from handover.daemon.profile import load_profile
    from handover.models import load_robot
    from handover.task.planner import Planner

    profile = load_profile(args.profile)
    config = profile.task
    if args.method:
        config = msgspec.structs.replace(
            config, adaptation=msgspec.structs.replace(config.adaptation, method=args.method))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    session = open_client_session(Connection.from_env(tuple(args.connect or ())), wait=True)
    planner = None
    try:
        planner = Planner(session, profile.robot.key_name, profile.robot.id, config,
                          capsule_set=profile.robot.capsule_set, tool=profile.robot.tool,
                          home=profile.robot.home, margin_m=profile.safety.margin_m,
                          goal_check=GoalChecker.for_robot(load_robot(
                              profile.robot.id, capsule_set=profile.robot.capsule_set,
                              tool=profile.robot.tool), profile))
        planner.start()
        print(f"planner for '{profile.robot.key_name}' ready: objects "
              f"{', '.join(sorted(planner.fsm.config.objects))}", file=sys.stderr, flush=True)
        try:
            while not done.wait(1.0):
                while planner.errors:
                    print(f"planner: {planner.errors.popleft()}", file=sys.stderr, flush=True)
        except KeyboardInterrupt:
            pass
    finally:
        if planner is not None:
            planner.close()
        session.close()
    return 0
