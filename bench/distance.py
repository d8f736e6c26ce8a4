"""Time of one full distance query: FK + capsule placement + all pairs + gradient.

One query is what the safety filter runs every control tick:
``data.update(q)`` (Pinocchio FK and joint Jacobians) then
``robot_human_distance(data, human)`` (every robot x human capsule pair, the closest
pair's witness points, normal and gradient n^T J). Default: the FANUC with its 7 link
capsules + the tool capsule against an 11-capsule human (the sample person of
``models/data/sample_human_kinect_v2.json`` without the right shin), a fresh random q
inside the joint limits for every query, the garbage collector off while timing (as in
the real-time loop).

Also timed on the same inputs, to justify the choice of backend (models/distance.py):
the vectorised numpy code for all pairs, and Coal called pair by pair from Python. And
the Coal path when the human changes every query (the worst case; perception updates it
at ~30 Hz, not every tick).

    handover bench distance --json [-- --iterations 20000 --robot kinova_gen3_7dof --k 3]
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from handover.bench.stats import summarize_us

PERIOD_S = 0.001
SAMPLE_HUMAN = Path(__file__).resolve().parent.parent / "models" / "data" / "sample_human_kinect_v2.json"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bench distance", description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=20000, help="queries per path (default 20000)")
    p.add_argument("--robot", default="fanuc_lrmate200id7l", help="robot id")
    p.add_argument("--human-capsules", type=int, default=11, help="human parts used, 1..12 (default 11)")
    p.add_argument("--k", type=int, default=1, help="closest pairs per query (default 1)")
    p.add_argument("--seed", type=int, default=0)
    # `handover bench distance --json` passes its --json on with the options (argparse
    # REMAINDER in the bench command): accept it here.
    p.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    return p


def _time(query, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and thread-CPU seconds of each query. On a loaded machine without a
    real-time kernel the wall-clock tail includes preemption by other processes; the
    CPU time is what the query itself costs."""
    wall = np.empty(len(qs))
    cpu = np.empty(len(qs))
    clock, cpu_clock = time.perf_counter, time.thread_time
    gc.collect()
    gc.disable()
    try:
        for n, q in enumerate(qs):
            c0 = cpu_clock()
            t0 = clock()
            query(q)
            wall[n] = clock() - t0
            cpu[n] = cpu_clock() - c0
    finally:
        gc.enable()
    return wall, cpu


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    from handover.models import PART_NAMES, load_human_file, load_robot, robot_human_distance
    from handover.models.distance import capsule_distances_coal, robot_human_distance_numpy

    args = _parser().parse_args(argv)
    load_before = os.getloadavg()[0]
    robot = load_robot(args.robot)
    full = load_human_file(SAMPLE_HUMAN)
    n_parts = max(1, min(args.human_capsules, len(PART_NAMES)))
    human = full.subset([p for p in PART_NAMES[:n_parts] if p in full.names])
    rng = np.random.default_rng(args.seed)
    qs = np.array([robot.random_q(rng) for _ in range(args.iterations)])
    data = robot.make_data()

    def coal_query(q):
        data.update(q)
        return robot_human_distance(data, human, k=args.k)

    def numpy_query(q):
        data.update(q)
        return robot_human_distance_numpy(data, human, k=args.k)

    # The human moves every query (1 mm back and forth): a full re-sync of the Coal scene.
    humans = [human.translated([0.001 * i, 0.0, 0.0]) for i in range(2)]

    def coal_query_new_human(q, _state=[0]):
        _state[0] ^= 1
        data.update(q)
        return robot_human_distance(data, humans[_state[0]], k=args.k)

    def coal_per_pair_query(q):
        data.update(q)
        return capsule_distances_coal(data.capsule_segments, data.capsule_radii, human.segments, human.radii)

    # Same answer from both backends on every configuration before timing anything.
    worst = 0.0
    for q in qs[: min(len(qs), 2000)]:
        worst = max(worst, abs(coal_query(q).min_distance - numpy_query(q).min_distance))
    results = {}
    paths = [("coal", coal_query, qs), ("numpy", numpy_query, qs),
             ("coal_new_human_each_query", coal_query_new_human, qs),
             ("coal_python_per_pair", coal_per_pair_query, qs[: max(1, len(qs) // 40)])]
    for name, query, inputs in paths:
        query(inputs[0])                                   # warm-up (scene, caches)
        if progress:
            print(f"bench distance: {name}, {len(inputs)} queries ...", file=progress)
        wall, cpu = _time(query, inputs)
        results[name] = {**summarize_us(wall, PERIOD_S), "cpu": summarize_us(cpu, PERIOD_S)}
    main = results["coal"]
    return {
        "robot": robot.id,
        "robot_capsules": len(robot.capsules),
        "human_capsules": len(human),
        "pairs": len(robot.capsules) * len(human),
        "k": args.k,
        "iterations": args.iterations,
        "query": "data.update(q) + robot_human_distance(data, human, k): FK, joint Jacobians, "
                 "capsule placement, all pairs, witness + gradient of the closest pair(s)",
        "backend": "coal (pinocchio.computeDistances over a GeometryModel)",
        "median_us": main["median_us"],
        "p99_us": main["p99_us"],
        "median_fraction_of_1ms": main["median_fraction_of_period"],
        "p99_fraction_of_1ms": main["p99_fraction_of_period"],
        "target_p99_fraction": 0.10,
        "meets_target": main["p99_fraction_of_period"] < 0.10,
        "cpu_median_us": main["cpu"]["median_us"],
        "cpu_p99_us": main["cpu"]["p99_us"],
        "load_average_1min_before": load_before,
        "load_average_1min_after": os.getloadavg()[0],
        "backends_max_abs_difference_m": worst,
        "paths": results,
    }
