"""Start and stop the rt process; and the rt process's own ``main``.

The daemon calls ``start_rt_process`` after creating the bridge and *before* opening any
Zenoh session. The child is a fresh interpreter (``python -m handover.rt_loop.process``),
not a fork: it inherits no threads, no event loop and no Zenoh runtime, and it never
imports zenoh. The profile travels on the child's stdin as msgspec JSON.

In the child: attach the bridge, build the pipeline for the profile's robot and the loop,
apply the real-time set-up with its policy (before the robot is up: from then on every
robot packet must be answered in its cycle), activate the robot, and start ticking at
once (lifecycle STARTING -> ACTIVE, which is the daemon's readiness signal); then tick until SIGTERM (robot to rest, FANUC
last-data + Stop / Kortex Stop), a lost daemon heartbeat (the same), or a failure.
Exit codes are ``LoopEnd`` values; 2 means start-up failed (see the events).
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time

import msgspec

from handover.errors import CommunicationError
from handover.rt_loop.bridge import Bridge, EventKind, Lifecycle

__all__ = ["RtProcess", "start_rt_process", "make_pipeline", "main"]

_STARTUP_FAILED = 2


class RtProcess:
    """Handle on a running rt process (the daemon's side)."""

    def __init__(self, popen: subprocess.Popen) -> None:
        self._popen = popen

    @property
    def pid(self) -> int:
        return self._popen.pid

    @property
    def exitcode(self) -> int | None:
        """None while running; the exit code, or -signal if a signal ended it."""
        return self._popen.poll()

    def is_alive(self) -> bool:
        return self._popen.poll() is None

    def wait_ready(self, bridge: Bridge, timeout_s: float) -> Lifecycle:
        """Wait until the rt loop reports ACTIVE (robot up); raise CommunicationError
        if it fails, exits or takes longer than ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            bridge.state.read()
            lifecycle = Lifecycle(int(bridge.state.value["lifecycle"]))
            if lifecycle == Lifecycle.ACTIVE:
                return lifecycle
            if lifecycle == Lifecycle.ERROR or not self.is_alive():
                raise CommunicationError(
                    f"rt process {self.pid} failed to start (lifecycle {lifecycle.name}, "
                    f"exit code {self.exitcode}); see its events")
            if time.monotonic() > end:
                raise CommunicationError(f"rt process {self.pid} not ready after "
                                         f"{timeout_s:g} s (lifecycle {lifecycle.name})")
            time.sleep(0.005)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM (robot to rest, then the session ends); SIGKILL after ``timeout_s``."""
        if self.is_alive():
            self._popen.send_signal(signal.SIGTERM)
            try:
                self._popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.exitcode

    def kill(self) -> None:
        if self.is_alive():
            self._popen.kill()
            self._popen.wait()


def start_rt_process(profile, bridge_name: str, *, allow_non_rt: bool,
                     max_human_capsules: int = 32) -> RtProcess:
    """Start the rt process for ``profile`` (a ``handover.daemon.profile.RobotProfile``)
    on the bridge ``bridge_name``; ``allow_non_rt`` is libfranka's kIgnore."""
    args = [sys.executable, "-m", "handover.rt_loop.process", "--bridge", bridge_name,
            "--max-human-capsules", str(max_human_capsules)]
    if allow_non_rt:
        args.append("--allow-non-rt")
    popen = subprocess.Popen(args, stdin=subprocess.PIPE, close_fds=True)
    try:
        popen.stdin.write(msgspec.json.encode(profile))
        popen.stdin.close()
    except BrokenPipeError:
        pass  # the child died at once; exitcode tells
    return RtProcess(popen)


def make_pipeline(profile, model):
    """The tick pipeline for the profile's robot (adapter + controllers)."""
    if profile.adapter_section == "fanuc":
        from handover.rt_loop.fanuc_pipeline import FanucPipeline
        return FanucPipeline.from_profile(profile, model)
    from handover.rt_loop.kinova_pipeline import KinovaPipeline
    return KinovaPipeline.from_profile(profile, model)


def _fail(bridge: Bridge, text: str) -> int:
    print(f"handover rt: {text}", file=sys.stderr, flush=True)
    bridge.events.try_push(time.monotonic(), EventKind.FAULT, _STARTUP_FAILED, text[:96])
    # min_distance: no measurement (the slot starts zeroed, which would read as contact)
    bridge.state.write(t_mono=time.monotonic(), lifecycle=Lifecycle.ERROR,
                       min_distance=float("inf"))
    return _STARTUP_FAILED


def _run_child(profile, model, bridge: Bridge, allow_non_rt: bool) -> int:
    from handover.rt_loop.clock import MonotonicClock
    from handover.rt_loop.loop import RtLoop
    from handover.rt_loop.realtime import setup_realtime
    from handover.rt_loop.stall import stall_from_env

    shutdown: list[str] = []

    def on_signal(signum, _frame):
        shutdown.append(signal.Signals(signum).name)
        if loop is not None:
            loop.request_shutdown(shutdown[0])

    loop = None
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        pipeline = make_pipeline(profile, model)
    except Exception as exc:  # a profile the adapter refuses: nothing was started
        return _fail(bridge, f"{type(exc).__name__}: {exc}")
    loop = RtLoop(pipeline, bridge, profile.rt,
                  MonotonicClock(spin_s=profile.rt.spin_us * 1e-6),
                  q_lower=model.q_lower, q_upper=model.q_upper)
    try:
        loop.stall = stall_from_env()
    except Exception as exc:  # a malformed injection request: refuse to start
        return _fail(bridge, f"{type(exc).__name__}: {exc}")
    if loop.stall is not None:
        print(f"handover rt: {loop.stall.describe()}", file=sys.stderr, flush=True)
    try:
        # Real-time first: once the robot is activated its packets must be answered
        # every cycle, so nothing slow (mlockall, the GC's last collection) may come after.
        loop.realtime = setup_realtime(profile.rt, allow_non_rt=allow_non_rt)
        print(f"handover rt: {loop.realtime.summary()}", file=sys.stderr, flush=True)
        pipeline.activate()
    except Exception as exc:  # start-up: report why, release whatever was brought up
        text = f"{type(exc).__name__}: {exc}"
        try:
            pipeline.finish()
        except Exception as finish_exc:  # the first cause is the one to report
            text += f"; releasing the robot failed too: {finish_exc}"
        return _fail(bridge, text)
    if shutdown:
        loop.request_shutdown(shutdown[0])
    return int(loop.run())


def main(argv: list[str] | None = None) -> int:
    from handover.daemon.profile import RobotProfile
    from handover.models import load_robot

    parser = argparse.ArgumentParser(prog="python -m handover.rt_loop.process",
                                     description="the rt loop of one robot (started by the daemon)")
    parser.add_argument("--bridge", required=True, help="shared-memory bridge name")
    parser.add_argument("--max-human-capsules", type=int, default=32)
    parser.add_argument("--allow-non-rt", action="store_true",
                        help="run without SCHED_FIFO / locked memory (emulator, tests)")
    args = parser.parse_args(argv)
    profile = msgspec.json.decode(sys.stdin.buffer.read(), type=RobotProfile)
    model = load_robot(profile.robot.id, capsule_set=profile.robot.capsule_set,
                       tool=profile.robot.tool)
    bridge = Bridge.attach(args.bridge, model.nq, args.max_human_capsules)
    try:
        return _run_child(profile, model, bridge, args.allow_non_rt)
    finally:
        bridge.close()


if __name__ == "__main__":
    sys.exit(main())
