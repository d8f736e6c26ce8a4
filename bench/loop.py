"""``handover bench loop``: the FANUC rt loop at 1 kHz against the emulator, as deployed.

Starts ``handover sim-robot fanuc`` on loopback and the real rt process
(``start_rt_process``) with the shipped FANUC profile, its ``[rt]`` settings (SCHED_FIFO
priority, CPU pinning, mlockall; with ``--allow-non-rt`` semantics, so the figures say
what was obtained), no final spin unless ``--spin-us`` is given. This process plays the
daemon: heartbeats and a person's capsules at 50 Hz (the person sways between 0.7 and
1.3 m from the base, so the distance monitor and JSSA see a moving human), and a new
joint goal every ``--goal-every`` seconds between two poses.

Reported (all measured inside the rt process, log-histogram percentiles with 0.5 %
bins): wake latency after each 1 ms deadline, compute time per tick, status-to-command
latency (arrival of the 8 ms status packet to the answer leaving), overruns, missed
deadlines, statuses answered late; and the emulator's own counters and alarm count.

Then, unless ``--latency-goals 0``, ``goal_latency``: a real ``handover daemon`` against a
fresh emulator, and ``--latency-goals`` goals sent by a Zenoh client (alternately
``rpc/move`` and the ``goal`` topic), each timed from its sending to the first Stream
Motion command that moves toward it (``first_command``) and to the first state showing
it under way (``state_moving``); see ``handover.bench._goal_latency``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TextIO

import msgspec
import numpy as np

from handover.daemon.profile import load_profile
from handover.errors import ValidationError
from handover.rt_loop.bridge import STATE_TIMING, Bridge, EventKind
from handover.rt_loop.process import start_rt_process

_POSES = (np.array([0.6, 0.3, -0.2, 0.4, 0.5, 1.0]), np.array([-0.4, 0.1, 0.1, -0.3, -0.4, -0.8]))


def _options(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="handover bench loop", description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=60.0, help="measured run length (default 60)")
    p.add_argument("--spin-us", type=float, default=0.0, help="final spin per sleep (default 0)")
    p.add_argument("--priority", type=int, default=None,
                   help="SCHED_FIFO priority (default: the profile's; 0 = SCHED_OTHER)")
    p.add_argument("--cpu", type=int, default=None, help="pin the rt process (-1 = no pinning)")
    p.add_argument("--no-lock-memory", action="store_true", help="skip mlockall")
    p.add_argument("--goal-every", type=float, default=2.0, help="seconds between goals")
    p.add_argument("--latency-goals", type=int, default=20,
                   help="goals for the goal-to-first-command latency through Zenoh with a "
                   "real daemon (default 20; 0 = skip)")
    args = p.parse_args(argv)
    if not 0 <= args.latency_goals <= 1000:
        raise ValidationError(f"--latency-goals {args.latency_goals} is outside [0, 1000]",
                              field="latency_goals", value=args.latency_goals,
                              allowed="[0, 1000]")
    if not (math.isfinite(args.seconds) and 1.0 <= args.seconds <= 3600.0):
        raise ValidationError(f"--seconds {args.seconds} is outside [1, 3600] s",
                              field="seconds", value=args.seconds, allowed="[1, 3600]")
    return args


class _Daemon(threading.Thread):
    """Heartbeat, human capsules and goals into the bridge, as the daemon would."""

    def __init__(self, bridge: Bridge, goal_every_s: float) -> None:
        super().__init__(daemon=True)
        self.bridge = bridge
        self.goal_every_s = goal_every_s
        self.stop = threading.Event()
        self.goals = 0

    def run(self) -> None:
        b = self.bridge
        segs = np.zeros((b.max_human_capsules, 2, 3))
        radii = np.zeros(b.max_human_capsules)
        radii[:3] = [0.2, 0.25, 0.1]            # head, torso, forearm
        t0 = time.monotonic()
        next_goal = t0
        while not self.stop.wait(0.02):
            now = time.monotonic()
            x = 1.0 + 0.3 * math.sin(2 * math.pi * 0.25 * (now - t0))
            segs[0] = [[x, 0.3, 1.6], [x, 0.3, 1.6]]
            segs[1] = [[x, 0.3, 0.9], [x, 0.3, 1.4]]
            segs[2] = [[x - 0.1, 0.1, 1.1], [x - 0.35, 0.05, 1.1]]
            b.daemon_heartbeat.write(t_mono=now, pid=os.getpid())
            b.human.write(t_capture_mono=now, n=3, segments=segs, radii=radii)
            if now >= next_goal:
                self.goals += 1
                b.goal.write(goal_id=self.goals, t_mono=now, q=_POSES[self.goals % 2],
                             speed_scale=1.0)
                next_goal = now + self.goal_every_s


def _start_emulator(workdir: Path, *extra: str) -> tuple[subprocess.Popen, str, int, Path]:
    ready, report = workdir / "ready", workdir / "emulator.json"
    proc = subprocess.Popen([sys.executable, "-m", "handover", "sim-robot", "fanuc",
                             "--address", "127.0.0.1:0", "--ready-file", str(ready),
                             "--report", str(report), *extra])
    end = time.monotonic() + 30.0
    while not (ready.exists() and ready.read_text().strip()):
        if time.monotonic() > end or proc.poll() is not None:
            proc.kill()
            raise RuntimeError("the FANUC emulator did not start")
        time.sleep(0.02)
    host, port = ready.read_text().strip().rsplit(":", 1)
    return proc, host, int(port), report


def _profile(args: argparse.Namespace, host: str, port: int):
    profile = load_profile("fanuc_lrmate200id7l")
    rt = profile.rt
    changes: dict = {"spin_us": args.spin_us}
    if args.priority is not None:
        changes["priority"] = args.priority
    if args.cpu is not None:
        changes["cpu"] = None if args.cpu < 0 else args.cpu
    if args.no_lock_memory:
        changes["lock_memory"] = False
    rt = msgspec.structs.replace(rt, **changes).validate()
    return msgspec.structs.replace(profile, rt=rt, fanuc=msgspec.structs.replace(
        profile.fanuc, address=host, port=port))


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    args = _options(argv)
    with tempfile.TemporaryDirectory(prefix="handover-bench-loop-") as tmp:
        emulator, host, port, report_path = _start_emulator(Path(tmp))
        profile = _profile(args, host, port)
        bridge = Bridge.create(None, 6)
        daemon = _Daemon(bridge, args.goal_every)
        daemon.start()
        rt = start_rt_process(profile, bridge.name, allow_non_rt=True)
        try:
            rt.wait_ready(bridge, timeout_s=60.0)
            end = time.monotonic() + args.seconds
            while time.monotonic() < end and rt.is_alive():
                time.sleep(min(1.0, max(0.0, end - time.monotonic())))
                if progress:
                    s = bridge.state.snapshot()
                    print(f"  {s['ticks']:>7} ticks, wake p99 {s['wake_p99_us']:.0f} us, "
                          f"compute p99 {s['compute_p99_us']:.0f} us, overruns {s['overruns']}",
                          file=progress, flush=True)
            state = bridge.state.snapshot()
            exit_code = rt.stop(timeout_s=20.0)
        finally:
            rt.kill()
            daemon.stop.set()
            daemon.join()
            events = bridge.events.drain()
            bridge.close()
            bridge.unlink()
            emulator.terminate()
            emulator.wait(timeout=20)
        emu = json.loads(report_path.read_text())
        latency = _goal_latency(Path(tmp), args.latency_goals, progress) \
            if args.latency_goals else None
    started = next((e.text for e in events if e.kind == EventKind.STARTED), "")
    faults = [e.text for e in events if e.kind == EventKind.FAULT]
    timing = {name: round(float(state[name]), 1) for name in STATE_TIMING}
    return {
        "seconds": args.seconds,
        "period_us": profile.rt.period * 1e6,
        "realtime": started,
        "rt_config": msgspec.to_builtins(profile.rt),
        "ticks": int(state["ticks"]),
        "overruns": int(state["overruns"]),
        "missed_deadlines": int(state["missed_deadlines"]),
        "late_replies": int(state["missed_replies"]),
        "torn_reads": int(state["torn_reads"]),
        "goals": daemon.goals,
        "min_distance_m": float(state["min_distance"]),
        **timing,
        "rt_exit_code": exit_code,
        "faults": faults,
        "emulator": {"alarms": len(emu["alarms"]), "counters": emu["counters"],
                     "reply_latency": emu.get("reply_latency")},
        "goal_latency": latency,
    }


def _goal_latency(workdir: Path, goals: int, progress: TextIO | None) -> dict:
    """The daemon phase: its own emulator, so the rt-loop figures above stay untouched."""
    from handover.bench._goal_latency import measure

    phase = workdir / "goal-latency"
    phase.mkdir()
    if progress:
        print(f"goal-to-first-command latency: daemon + emulator, {goals} goals",
              file=progress, flush=True)
    # the deepest command buffer a controller allows ($PKT_STACK 10, 80 ms): a loaded
    # machine's late answer does not end the phase; the arrival times measured do not
    # depend on it, and every underflow is still counted and reported
    emulator, host, port, report_path = _start_emulator(phase, "--buffer-cycles", "10")
    try:
        out = measure((host, port), phase, goals, progress)
    finally:
        emulator.terminate()
        emulator.wait(timeout=20)
    emu = json.loads(report_path.read_text())
    out["emulator"] = {"alarms": len(emu["alarms"]),
                       "underflows": emu["counters"]["underflows"],
                       "commands_received": emu["counters"]["commands_received"]}
    return out


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1:], progress=sys.stderr), indent=2))
