"""``handover ctl VERB``: operate a running system from the shell, one RPC per verb.

    handover ctl --robot cell1 status
    handover ctl --robot cell1 move 0,0.2,-0.1,0,-1.2,0 --speed 0.3 --wait
    handover ctl --robot cell1 handover drill          # live phase display until done
    handover ctl --robot cell1 cancel | stop | estop | reset
    handover ctl --robot cell1 watch                   # live status line

Exit codes: 0 done, 1 the request was refused or the handover failed, 2 a usage error or
nobody answering.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from handover.errors import ValidationError

NAME = "ctl"
HELP = "operate a running robot: status, move, handover, cancel, stop, estop, reset, watch"

_VERBS = ("status", "move", "handover", "cancel", "stop", "estop", "reset", "watch")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="fanuc",
                        help="robot name on Zenoh (profile [robot] name; default %(default)s)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint (repeatable; default tcp/127.0.0.1:7447)")
    parser.add_argument("--zenoh-user", default=None, help="user on a secured deployment")
    parser.add_argument("--zenoh-password-file", default=None, help="file holding the password")
    parser.add_argument("--timeout", type=float, default=3.0, help="RPC deadline in seconds")
    parser.add_argument("--json", action="store_true", help="print replies as JSON")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    sub.add_parser("status", help="robot and planner status")
    move = sub.add_parser("move", help="move to a joint goal (rad, comma separated)")
    move.add_argument("q", help="joint goal, e.g. 0,0.2,-0.1,0,-1.2,0")
    move.add_argument("--speed", type=float, default=1.0, help="speed scale in (0, 1]")
    move.add_argument("--wait", action="store_true", help="wait until the goal is reached")
    ho = sub.add_parser("handover", help="hand an object to the person and wait for the cycle")
    ho.add_argument("object", nargs="?", default=None, help="object name (default: the profile's)")
    ho.add_argument("--no-wait", action="store_true", help="return once the planner accepted")
    ho.add_argument("--timeout-s", type=float, default=300.0, help="give up waiting after this")
    cancel = sub.add_parser("cancel", help="cancel the running handover")
    cancel.add_argument("--abort", action="store_true", help="stop where the robot is instead")
    for verb in ("stop", "estop", "reset"):
        sub.add_parser(verb, help=f"{verb} the robot")
    watch = sub.add_parser("watch", help="a live status line of the robot")
    watch.add_argument("--seconds", type=float, default=None, help="stop after this long")


def _parse_q(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValidationError(f"joint goal {text!r} is not a comma-separated list of numbers",
                              field="q", value=text) from None


def _print(args, reply) -> None:
    from handover.record.json_view import to_named

    if args.json:
        print(json.dumps(to_named(reply)))
        return
    for key, value in to_named(reply).items():
        if key not in ("v", "reply"):
            print(f"{key:>18}: {value}")


def _state_line(state) -> str:
    d = "   -   " if state.min_distance is None else f"{state.min_distance:6.3f}"
    q = " ".join(f"{x:+.3f}" for x in state.q)
    return (f"{state.lifecycle.value:>8} {state.motion.value:<15} d_min {d} m  "
            f"constraints {state.active_constraints}  goal {state.goal_id}"
            f"{' reached' if state.goal_reached else '        '}  q [{q}]"
            f"{_bad_packets(state.counters)}")


_PACKETS = (("foreign", "foreign_packets"), ("malformed", "malformed_packets"),
            ("missed", "missed_statuses"), ("stale", "stale_statuses"))


def _bad_packets(counters) -> str:
    """The robot link's bad packets, once there were any: someone watching sees foreign
    or malformed Stream Motion traffic arrive (nothing is shown while all are 0)."""
    counts = [(label, getattr(counters, name)) for label, name in _PACKETS]
    if not any(n for _, n in counts):
        return ""
    return "  packets " + " ".join(f"{label} {n}" for label, n in counts)


def _watch(client, seconds: float | None) -> int:
    start = time.monotonic()
    last = 0.0
    for state in client.states(timeout_s=5.0):
        now = time.monotonic()
        if now - last >= 0.1:
            print("\r" + _state_line(state), end="", flush=True)
            last = now
        if seconds is not None and now - start >= seconds:
            break
    print()
    return 0


def _handover(client, args) -> int:
    from handover.clients import HandoverFailed

    handle = client.handover(args.object)
    print(f"handover of '{handle.object}' accepted", file=sys.stderr)
    if args.no_wait:
        return 0
    try:
        handle.wait(timeout_s=args.timeout_s,
                    on_phase=lambda c: print(f"  {c.t:10.2f}  {c.band:<8} {c.phase:<13} {c.reason}",
                                             file=sys.stderr))
    except HandoverFailed as exc:
        print(f"handover failed: {exc}", file=sys.stderr)
        return 1
    print(f"handover of '{handle.object}' complete", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    from handover.clients import Connection, HandoverClient, RequestRejected

    if args.verb == "move":
        args.q = _parse_q(args.q)  # a typo is reported before anything is contacted
    conn = Connection.from_env(tuple(args.connect or ()), password_file=args.zenoh_password_file,
                               **({"user": args.zenoh_user} if args.zenoh_user else {}))
    with HandoverClient(args.robot, conn, timeout_s=args.timeout) as client:
        try:
            return _dispatch(client, args)
        except RequestRejected as exc:
            print(f"handover ctl {args.verb}: refused: {exc}", file=sys.stderr)
            return 1


def _dispatch(client, args) -> int:
    from handover.clients import NoServerError

    verb = args.verb
    if verb == "status":
        _print(args, client.status())
        try:
            _print(args, client.task_status())
        except NoServerError:
            print("           planner: not running", file=sys.stderr)
        return 0
    if verb == "move":
        reply = client.move(args.q, speed_scale=args.speed)
        _print(args, reply)
        if args.wait:
            client.wait_for_goal(reply.goal_id, timeout_s=60.0)
            print(f"goal {reply.goal_id} reached", file=sys.stderr)
        return 0
    if verb == "handover":
        return _handover(client, args)
    if verb == "cancel":
        _print(args, client.cancel(abort=args.abort))
        return 0
    if verb in ("stop", "estop", "reset"):
        _print(args, getattr(client, verb)())
        return 0
    if verb == "watch":
        return _watch(client, args.seconds)
    raise ValidationError(f"unknown verb {verb!r}; known: {', '.join(_VERBS)}", field="verb")
