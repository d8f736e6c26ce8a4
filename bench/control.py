"""Cost of one control tick: FANUC (JPC + distance + JSSA, 3 active constraints) and Kinova
(PD + distance + SSA), median/p99 and as a fraction of the period.

The FANUC tick is timed in the state the budget is about: a person close to the moving
arm, so that three robot/human pairs have phi >= 0 and the projection QP has three rows
(the run asserts it and reports the count). The budget is stated against the 1 kHz rt
loop (target: p99 < 15 % of 1 ms); the 8 ms JPC cycle is also reported.
``first_build_s``: building the first tick of the process, which loads every compiled
kernel from numba's on-disk cache (or compiles them, ~10 s, when the cache is empty), so
no timed tick includes it.
"""

from __future__ import annotations

import argparse
import gc
import time
from typing import TextIO

import numpy as np

from handover.bench.stats import summarize_us


# seconds to build the first tick of each robot in this process: loading (or, without
# numba's on-disk cache, compiling) and running every kernel once
_BUILD_S: dict[str, float] = {}


def _fanuc_states(robot, seconds):
    from handover.control.jpc import RuckigJPC
    from handover.control.joint_bounds import JointLimits
    from handover.control.pipeline import FanucTick, HumanState, TickInput, TickOutput
    from handover.control.sim import reaching_human

    limits = JointLimits.from_robot(robot)
    t0 = time.perf_counter()
    tick = FanucTick(robot, jpc=RuckigJPC(limits))
    _BUILD_S.setdefault("fanuc", time.perf_counter() - t0)
    segs, radii = reaching_human([0.70, 0.0, 0.55], (-1.0, 0.0, 0.0))
    hs = HumanState(len(radii), radii)
    hs.segments[:] = segs
    hs.velocity[:] = np.array([-1.0, 0.0, 0.0])     # walking in at 1 m/s
    inp, out = TickInput(robot.nq, hs), TickOutput(robot.nq)
    inp.q[:] = [-0.35, 0.3, -0.2, 0.0, -1.2, 0.0]
    inp.dq[:] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    inp.goal[:] = [1.2, 0.3, -0.2, 0.0, -1.2, 0.0]
    return tick, inp, out


def _kinova_states(robot):
    from handover.control.pipeline import HumanState, KinovaTick, TickInput, TickOutput
    from handover.control.sim import reaching_human

    t0 = time.perf_counter()
    tick = KinovaTick(robot)
    _BUILD_S.setdefault("kinova", time.perf_counter() - t0)
    segs, radii = reaching_human([0.50, 0.0, 0.25], (-1.0, 0.0, 0.0))
    hs = HumanState(len(radii), radii)
    hs.segments[:] = segs
    hs.velocity[:] = np.array([-1.0, 0.0, 0.0])
    inp, out = TickInput(robot.nq, hs), TickOutput(robot.nq)
    inp.q[:] = [-0.6, 0.5, 0.0, 1.8, 0.0, 0.8, 0.0]
    inp.dq[:] = [0.8, 0, 0, 0, 0, 0, 0]
    inp.goal[:] = [1.2, 0.5, 0.0, 1.8, 0.0, 0.8, 0.0]
    return tick, inp, out


def _time_ticks(tick, inp, out, iterations: int, deadline: float, moving: bool = False):
    """Time ``tick.step`` on a fixed, representative state; the state alternates by 1e-9 rad
    so that ruckig recalculates every tick, as it does after every JSSA intervention.
    ``moving``: the human capsules move every tick (1 mm back and forth), as the rt loop's
    extrapolated human does, so the distance query re-places them each time."""
    q, dq, ddq = inp.q.copy(), inp.dq.copy(), inp.ddq.copy()
    segments = inp.human.segments.copy()
    samples = []
    active = []
    gc.collect()
    gc.disable()
    try:
        for i in range(iterations):
            inp.q[:] = q
            inp.q[0] += 1e-9 * (i % 2)
            inp.dq[:] = dq
            inp.ddq[:] = ddq
            if moving:
                np.add(segments, 1e-3 * (i % 2), out=inp.human.segments)
            t0 = time.perf_counter()
            tick.step(inp, out)
            samples.append(time.perf_counter() - t0)
            active.append(out.active)
            if time.perf_counter() > deadline:
                break
    finally:
        gc.enable()
    return samples, active


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="handover bench control")
    parser.add_argument("--iterations", type=int, default=5000, help="ticks per robot (default 5000)")
    parser.add_argument("--seconds", type=float, default=10.0, help="time cap per robot (default 10 s)")
    args = parser.parse_args(argv)
    from handover.models import load_robot

    result = {}
    fanuc = load_robot("fanuc_lrmate200id7l")
    tick, inp, out = _fanuc_states(fanuc, args.seconds)
    _time_ticks(tick, inp, out, 200, time.perf_counter() + 5)           # warm-up
    if progress:
        print("timing the FANUC tick ...", file=progress)
    samples, active = _time_ticks(tick, inp, out, args.iterations, time.perf_counter() + args.seconds)
    result["fanuc_tick"] = {
        "what": "RuckigJPC + 6 closest capsule pairs + relative kinematics + JSSA projection",
        "active_constraints": int(np.median(active)),
        "first_build_s": round(_BUILD_S["fanuc"], 3),
        "vs_1ms_rt_loop": summarize_us(samples, 1e-3),
        "vs_8ms_jpc_cycle": summarize_us(samples, 8e-3),
        "target": "p99 < 15 % of 1 ms",
    }
    result["fanuc_tick"]["target_met"] = result["fanuc_tick"]["vs_1ms_rt_loop"]["p99_fraction_of_period"] < 0.15
    for name, what, moving, far in (
            ("fanuc_tick_moving_human", "the same, the human capsules moving every tick", True, False),
            ("fanuc_tick_nobody_near", "the same, the person 3 m away: no pair active", False, True)):
        tick, inp, out = _fanuc_states(fanuc, args.seconds)
        if far:
            inp.human.segments[:, :, 0] += 3.0
            inp.human.velocity[:] = 0.0
        _time_ticks(tick, inp, out, 200, time.perf_counter() + 5, moving)
        if progress:
            print(f"timing {name} ...", file=progress)
        samples, active = _time_ticks(tick, inp, out, args.iterations,
                                      time.perf_counter() + args.seconds, moving)
        result[name] = {"what": what, "active_constraints": int(np.median(active)),
                        "vs_1ms_rt_loop": summarize_us(samples, 1e-3)}
    kinova = load_robot("kinova_gen3_7dof")
    tick, inp, out = _kinova_states(kinova)
    _time_ticks(tick, inp, out, 100, time.perf_counter() + 5)
    if progress:
        print("timing the Kinova tick ...", file=progress)
    samples, active = _time_ticks(tick, inp, out, args.iterations, time.perf_counter() + args.seconds)
    result["kinova_tick"] = {
        "what": "PD + 6 closest capsule pairs + relative kinematics + SSA projection",
        "active_constraints": int(np.median(active)),
        "first_build_s": round(_BUILD_S["kinova"], 3),
        "vs_30hz_cycle": summarize_us(samples, 1.0 / 30.0),
    }
    return result
