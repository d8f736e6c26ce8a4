"""Kinova tick on the fake Gen3: feedback + PD + distance + SSA + joint-speed command.

Two runs of ``KinovaControlPath`` with a person walking up to the arm (so SSA works):

- ``in_process``: ``FakeGen3`` in this process, cycles back to back for ``--iterations``;
  the backend calls cost almost nothing, so this is the controller's own time;
- ``remote``: the fake in its own process (``handover sim-robot kinova``) over TCP on
  127.0.0.1, paced at the profile rate for ``--seconds``; this adds two real round trips
  per cycle, the shape of the real arm's (whose network and firmware time is not here).

Figures: per-cycle time median / p99 (also as a fraction of the 33 ms period), its parts
(feedback round trip, compute, command round trip), overruns, and the share of cycles in
which SSA had an active constraint.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from typing import TextIO

import numpy as np

from handover.bench.stats import summarize_us

HOME_DEG = [0, 15, 180, -130, 0, 55, 90]
GOALS_DEG = ([0, 40, 180, -90, 0, 50, 90], [-25, 45, 170, -80, 10, 40, 80], HOME_DEG)


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="handover bench kinova")
    p.add_argument("--iterations", type=int, default=3000, help="in-process cycles")
    p.add_argument("--seconds", type=float, default=10.0, help="paced remote run length")
    p.add_argument("--no-remote", action="store_true", help="skip the cross-process run")
    # `handover bench kinova --json` hands its --json on with the options
    p.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


class _Scene:
    """A person walking up to the arm; the human state the control path reads."""

    def __init__(self, path) -> None:
        from handover.control.human_motion import HumanMotionEstimator
        from handover.control.pipeline import KinovaTick
        from handover.control.sim import LinearApproach, reaching_human

        segments, radii = reaching_human(hand_tip=[0.62, 0.0, 0.45], facing=[-1, 0, 0])
        self.person = LinearApproach(segments, radii, direction=[-1, 0, 0], speed=0.4,
                                     distance=0.7, start_time=0.5)
        self.estimator = HumanMotionEstimator(len(radii), **KinovaTick.HUMAN_ESTIMATE)
        self.human = path.human

    def update(self, t: float) -> None:
        self.estimator.update(t, self.person.segments_at(t))
        h = self.human
        self.estimator.state_at(t, h.segments, h.velocity, h.acceleration)


def _make_path(robot, backend):
    from handover.adapters.kortex.config import KortexConfig
    from handover.adapters.kortex.control_path import KinovaControlPath
    from handover.control.pipeline import HumanState
    from handover.control.sim import HUMAN_RADII
    from handover.control.ssa import SSAParams

    return KinovaControlPath(robot, backend, config=KortexConfig(backend="fake"),
                             ssa=SSAParams(margin=0.05, eta=0.5),
                             human=HumanState(len(HUMAN_RADII), HUMAN_RADII))


def _run_cycles(path, n: int, sim_period: float, pace: bool) -> dict:
    """``n`` cycles; ``sim_period`` advances the scene's time, ``pace`` sleeps to deadlines."""
    scene = _Scene(path)
    goals = [np.radians(g) for g in GOALS_DEG]
    parts = np.zeros((n, 4))
    active = overruns = errors = 0
    deadline = time.monotonic()
    for k in range(n):
        scene.update(k * sim_period)
        rep = path.cycle(goals[k * len(goals) // n])
        parts[k] = (rep.cycle_s, rep.feedback_s, rep.compute_s, rep.command_s)
        active += rep.active_constraints > 0
        overruns += rep.overrun
        errors += rep.result == 3
        if pace:
            deadline += path.period_s
            time.sleep(max(0.0, deadline - time.monotonic()))
    period = path.period_s
    return {
        "cycle": summarize_us(parts[:, 0], period),
        "feedback_round_trip": summarize_us(parts[:, 1]),
        "compute": summarize_us(parts[:, 2], period),
        "command_round_trip": summarize_us(parts[:, 3]),
        "overruns": int(overruns),
        "errors": int(errors),
        "ssa_active_fraction": active / n,
    }


def _in_process(robot, iterations: int) -> dict:
    from handover.adapters.kortex.fake import FakeGen3

    path = _make_path(robot, FakeGen3(np.radians(HOME_DEG)))
    path.activate()
    try:
        return _run_cycles(path, iterations, path.period_s, pace=False)
    finally:
        path.deactivate()


def _remote(robot, seconds: float) -> dict:
    from handover.adapters.kortex.fake_server import RemoteFakeBackend

    proc = subprocess.Popen(
        [sys.executable, "-m", "handover", "sim-robot", "kinova", "--port", "0",
         "--q0-deg", *map(str, HOME_DEG)], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        port = int(line.rsplit(":", 1)[1])
        path = _make_path(robot, RemoteFakeBackend("127.0.0.1", port))
        path.activate()
        try:
            return _run_cycles(path, max(1, int(seconds / path.period_s)), path.period_s,
                               pace=True)
        finally:
            path.deactivate()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    from handover.models import load_robot

    args = _parse(argv)
    robot = load_robot("kinova_gen3_7dof")
    if progress:
        print(f"kinova: {args.iterations} in-process cycles ...", file=progress, flush=True)
    result = {"period_s": 1.0 / 30.0, "in_process": _in_process(robot, args.iterations)}
    if not args.no_remote:
        if progress:
            print(f"kinova: {args.seconds:g} s paced against the fake in its own process ...",
                  file=progress, flush=True)
        result["remote"] = _remote(robot, args.seconds)
    return result
