"""f() (user adaptation) solve time and distance, fast solver against the lab procedure.

For each robot: ``--cases`` random people (position and heading in front of the robot,
height, lean, left arm hanging or resting on the table, right hand offered at a random
point), the delivery goal from g()'s nominal offset, the nominal IK from the robot's home
configuration, then both solvers on the same problem. Reports the fast solver's time
(IK + search, p50/p95/max), the lab procedure's time, and the distance each gains over
plain IK, and how the fast solver's final distance compares with the lab's on every case.
Times are wall clock (``*_ms``, what the planner waits) and this thread's CPU time
(``*_cpu_ms``, which other load on a shared machine does not inflate).

    handover bench adapt --json [-- --cases 200 --seed 1 --robots fanuc_lrmate200id7l]
"""

from __future__ import annotations

import argparse
import time
from typing import TextIO

import numpy as np

from handover.errors import NoSolutionFound

HOME = {"fanuc_lrmate200id7l": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        # Kinova's factory "Home" (0, 15, 180, -130, 0, 55, 90 deg)
        "kinova_gen3_7dof": (0.0, 0.2618, 3.1416, -2.2689, 0.0, 0.9599, 1.5708)}


def random_person(robot_id: str, rng: np.random.Generator):
    """A scenario-free random person: (keypoints of the ground-truth body, goal)."""
    from handover.task import scenario as sc
    from handover.task.lighting import nominal_goal
    from handover.task.sim_human import SimulatedPerson

    x, y = rng.uniform(0.7, 1.3), rng.uniform(-0.45, 0.45)
    heading = rng.uniform(-0.35, 0.35)
    facing = (x - np.cos(heading), y - np.sin(heading))
    forward = np.array([-np.cos(heading), -np.sin(heading)])
    actions: list = []
    lean = rng.uniform(0.0, 0.25)
    if lean > 0.05:
        actions.append(sc.LeanIn(distance_m=lean))
    if rng.random() < 0.5:
        point = np.array([x, y]) + forward * rng.uniform(0.25, 0.45) + \
            np.array([-forward[1], forward[0]]) * rng.uniform(0.15, 0.3)
        actions.append(sc.RestArm(point=tuple(point)))
    target = np.array([x, y, 0.0]) + np.r_[forward, 0.0] * rng.uniform(0.35, 0.6) + \
        np.r_[forward[1], -forward[0], 0.0] * rng.uniform(-0.1, 0.25)
    target[2] = rng.uniform(0.1, 0.45)
    actions.append(sc.Reach(target=tuple(target)))
    scenario = sc.Scenario(robot=robot_id, sensor="kinect_v2",
                           person=sc.Person(position=(x, y), facing=facing,
                                            height_m=rng.uniform(1.55, 1.95)),
                           timeline=tuple(actions))
    person = SimulatedPerson(scenario)
    keypoints, _ = person.truth(person.duration)
    wrist = person.hand_position(person.duration)
    goal = nominal_goal(wrist)
    return scenario.layout, dict(zip(person._names, keypoints.tolist())), goal


def _pct(values: list[float], scale: float = 1.0) -> dict:
    a = np.asarray(values, float) * scale
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max()), "mean": float(a.mean()), "min": float(a.min())}


def bench_robot(robot_id: str, cases: int, rng: np.random.Generator,
                progress: TextIO | None) -> dict:
    from handover.models import human_from_keypoints, load_robot
    from handover.task.user_adaptation import (build_adaptation, solve_adaptation,
                                               solve_lab_procedure)

    robot = load_robot(robot_id)
    data = robot.make_data()
    fast_ms, search_ms, lab_ms, gain_fast, gain_lab, vs_lab = [], [], [], [], [], []
    fast_cpu_ms, lab_cpu_ms = [], []
    unreachable = 0
    while len(fast_ms) < cases:
        layout, keypoints, goal = random_person(robot_id, rng)
        human = human_from_keypoints(layout, keypoints)
        c0 = time.thread_time()
        try:
            problem = build_adaptation(robot, human, goal, q0=HOME[robot_id], data=data)
        except NoSolutionFound:
            unreachable += 1
            continue
        c1 = time.thread_time()
        fast = solve_adaptation(problem)
        c2 = time.thread_time()
        lab = solve_lab_procedure(problem)
        c3 = time.thread_time()
        fast_cpu_ms.append((c2 - c0) * 1e3)
        lab_cpu_ms.append((c1 - c0 + c3 - c2) * 1e3)
        fast_ms.append(fast.solve_s * 1e3)
        search_ms.append(fast.search_s * 1e3)
        lab_ms.append(lab.solve_s * 1e3)
        gain_fast.append(fast.d_adapted - fast.d_nominal)
        gain_lab.append(lab.d_adapted - lab.d_nominal)
        vs_lab.append(fast.d_adapted - lab.d_adapted)
        if progress and len(fast_ms) % 50 == 0:
            print(f"{robot_id}: {len(fast_ms)}/{cases}", file=progress)
    vs = np.asarray(vs_lab)
    return {
        "cases": cases, "unreachable_skipped": unreachable,
        "fast_solve_ms": _pct(fast_ms), "fast_search_ms": _pct(search_ms),
        "lab_solve_ms": _pct(lab_ms),
        "fast_solve_cpu_ms": _pct(fast_cpu_ms), "lab_solve_cpu_ms": _pct(lab_cpu_ms),
        "fast_distance_gain_m": _pct(gain_fast), "lab_distance_gain_m": _pct(gain_lab),
        "fast_minus_lab_distance_m": _pct(vs_lab),
        "fast_not_worse_than_lab_fraction": float(np.mean(vs >= -1e-3)),
        "fast_better_than_lab_fraction": float(np.mean(vs > 1e-3)),
    }


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="handover bench adapt")
    parser.add_argument("--cases", type=int, default=200, help="people per robot")
    parser.add_argument("--seed", type=int, default=1)
    # `handover bench adapt --json` hands its --json over with the options: accept it here.
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--robots", nargs="+",
                        default=["fanuc_lrmate200id7l", "kinova_gen3_7dof"])
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    return {"cases_per_robot": args.cases, "seed": args.seed,
            "robots": {r: bench_robot(r, args.cases, rng, progress) for r in args.robots}}
