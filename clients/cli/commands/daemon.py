"""``handover daemon``: run the controller daemon of one robot (what the systemd unit runs)."""

from __future__ import annotations

import argparse

NAME = "daemon"
HELP = "run the controller daemon of one robot: rt loop, Zenoh RPC and telemetry"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", required=True,
                        help="robot profile: a TOML file or a shipped id "
                             "(fanuc_lrmate200id7l, kinova_gen3_7dof)")
    parser.add_argument("--robot-address", metavar="HOST",
                        help="robot controller address, overriding the profile's")
    parser.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append",
                        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 "
                             "(repeatable; replaces the profile's list)")
    parser.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append",
                        help="Zenoh endpoint to connect to (repeatable; replaces the profile's)")
    parser.add_argument("--allow-non-rt", action="store_true",
                        help="drive the robot without SCHED_FIFO and locked memory "
                             "(emulator, tests, demo); what was obtained is always reported")
    parser.add_argument("--ready-timeout", type=float, default=30.0, metavar="SECONDS",
                        help="give up if the robot is not up after this long (default 30)")


def run(args: argparse.Namespace) -> int:
    from handover.daemon.profile import load_profile
    from handover.daemon.service import run_daemon
    from handover.errors import ValidationError

    if not args.ready_timeout > 0:
        raise ValidationError(f"--ready-timeout {args.ready_timeout} must be > 0 s",
                              field="ready_timeout", value=args.ready_timeout, allowed="> 0")
    profile = load_profile(args.profile)
    if args.robot_address:
        profile = profile.with_robot_address(args.robot_address)
    return run_daemon(profile, allow_non_rt=args.allow_non_rt, listen=args.zenoh_listen,
                      connect=args.zenoh_connect, ready_timeout_s=args.ready_timeout)
