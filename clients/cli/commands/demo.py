"""``handover demo``: a complete handover on a robot stand-in, recorded and summarised."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

NAME = "demo"
HELP = ("run a complete handover on a simulated robot and person: emulator, daemon, planner, "
        "perception; writes summary.json, demo.mcap and plots")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", choices=("fanuc", "kinova"), default=None,
                        help="fanuc: the Stream Motion emulator; kinova: the fake Gen3 "
                             "(default: the scenario's robot, fanuc without --scenario)")
    parser.add_argument("--scenario", type=Path, metavar="FILE",
                        help="the person's scenario (TOML; default: the robot's shipped "
                             "tool / workpiece handover)")
    parser.add_argument("--lighting", choices=("bright", "dark"),
                        help="lighting of the sensor model, overriding the scenario's")
    parser.add_argument("--sensor", choices=("kinect_v2", "realsense_openpose"),
                        help="sensor model (paper Table 1), overriding the scenario's")
    parser.add_argument("--out", type=Path, default=Path("handover-demo"), metavar="DIR",
                        help="output directory (default ./handover-demo/)")
    parser.add_argument("--timeout", type=float, default=100.0, metavar="SECONDS",
                        help="give up after this long (default 100)")
    parser.add_argument("--quiet", action="store_true", help="no live status line")


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def run(args: argparse.Namespace) -> int:
    from handover.clients.demo import DemoOptions, run_demo

    options = DemoOptions(robot=args.robot, scenario=args.scenario, lighting=args.lighting,
                          sensor=args.sensor, out=args.out, timeout_s=args.timeout).validate()
    signal.signal(signal.SIGTERM, _interrupt)   # the same clean way out as Ctrl-C
    result = run_demo(options, status=None if args.quiet else sys.stderr)
    if result.exit_code == 130:
        print("\ndemo interrupted: every process stopped", file=sys.stderr)
    s = result.summary
    d_min = s.get("min_distance_m")
    print(json.dumps({
        "outcome": s["outcome"], "completed": s["completed"],
        "min_distance_m": None if d_min is None else round(d_min, 4),
        "margin_m": s["margin_m"], "time_below_margin_s": s["time_below_margin_s"],
        "robot_alarms": len(s["robot_alarms"]), "elapsed_s": s["elapsed_s"],
        "out": str(result.out)}))
    return result.exit_code
