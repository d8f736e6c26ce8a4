"""The gripper through the rt loop: the bridge's GRIPPER verb, the supervisor's checks, and
each pipeline applying it to its robot and reporting what the robot confirms.

FANUC: the FANUC emulator over real UDP (its own process); the output travels in the
Stream Motion command packets and the emulator's I/O state is read back in its status
packets and its exit report. Kinova: the fake Gen3 behind the Kortex backend interface,
whose fingers move at a finite speed. The test plays the daemon between ticks; loops run
at normal priority and are bounded in ticks.
"""

from __future__ import annotations

import os
import time

import msgspec
import numpy as np
import pytest

from handover.daemon.profile import load_profile
from handover.models import load_robot
from handover.rt_loop.bridge import Bridge, EventKind, GripperState, Motion, Verb
from handover.rt_loop.clock import MonotonicClock
from handover.rt_loop.kinova_pipeline import _GripperWatch
from handover.rt_loop.loop import LoopEnd, RtLoop

from rt_helpers import emulator  # noqa: F401 - a fixture

pytestmark = pytest.mark.integration

FAR_AWAY = [[1.2, 0.6, 0.0], [1.2, 0.6, 1.6]]     # a person standing clear of the arm


class Rig:
    """A loop on a bridge with the daemon's side: heartbeat, human capsules, commands."""

    def __init__(self, profile, pipeline, nq: int) -> None:
        model = load_robot(profile.robot.id)
        self.bridge = Bridge.create(None, nq)
        rt = msgspec.structs.replace(profile.rt, policy="ignore", priority=0, lock_memory=False)
        self.pipeline = pipeline
        self.loop = RtLoop(pipeline, self.bridge, rt, MonotonicClock(), q_lower=model.q_lower,
                           q_upper=model.q_upper)
        self.counter = 0
        self.segments = np.zeros((self.bridge.max_human_capsules, 2, 3))
        self.segments[0] = FAR_AWAY
        self.radii = np.full(self.bridge.max_human_capsules, 0.15)

    def start(self) -> None:
        self.pipeline.activate()
        self.loop.start()

    def command(self, verb: Verb, arg: float = 0.0) -> int:
        self.counter += 1
        self.bridge.command.write(counter=self.counter, verb=verb, t_mono=time.monotonic(),
                                  arg=arg)
        return self.counter

    def run_until(self, done, max_ticks: int) -> dict:
        for _ in range(max_ticks):
            self.bridge.daemon_heartbeat.write(t_mono=time.monotonic(), pid=os.getpid())
            self.bridge.human.write(t_capture_mono=time.monotonic(), n=1,
                                    segments=self.segments, radii=self.radii)
            assert self.loop.tick() is None, "the loop ended early"
            state = self.bridge.state.snapshot()
            if done(state):
                return state
        return self.bridge.state.snapshot()

    def shut_down(self, max_ticks: int) -> LoopEnd | None:
        self.loop.request_shutdown("SIGTERM")
        for _ in range(max_ticks):
            self.bridge.daemon_heartbeat.write(t_mono=time.monotonic(), pid=os.getpid())
            end = self.loop.tick()
            if end is not None:
                self.loop.end_session(end)
                return end
        return None

    def close(self) -> None:
        self.pipeline.finish()
        self.bridge.close()
        self.bridge.unlink()


def gripper_is(value: GripperState):
    return lambda s: s["gripper"] == value


# --- FANUC ----------------------------------------------------------------------------

def fanuc_rig(profile) -> Rig:
    from handover.rt_loop.fanuc_pipeline import FanucPipeline
    model = load_robot(profile.robot.id)
    return Rig(profile, FanucPipeline.from_profile(profile, model), 6)


def test_fanuc_gripper_output_reaches_the_controller_and_is_confirmed(emulator):
    profile = emulator.profile()                   # status reports DI[1..16], not DO[1]
    rig = fanuc_rig(profile)
    try:
        rig.start()
        state = rig.run_until(lambda s: s["ticks"] > 50, 200)
        assert state["gripper"] == GripperState.UNKNOWN        # never commanded
        counter = rig.command(Verb.GRIPPER, 1.0)
        state = rig.run_until(gripper_is(GripperState.CLOSED), 500)
        assert state["gripper"] == GripperState.CLOSED and state["command_ack"] == counter
        assert rig.pipeline.client.digital_output.value == 1
        assert rig.shut_down(3000) == LoopEnd.SHUTDOWN
    finally:
        rig.close()
    report = emulator.finish()
    assert report["io"]["2:1"] is True                       # DO[1] on in the controller
    assert report["alarms"] == []
    assert report["counters"]["clean_stops"] == 1


def test_fanuc_gripper_state_is_the_bit_the_controller_reads_back(emulator):
    profile = emulator.profile()
    fanuc = msgspec.structs.replace(profile.fanuc, read_io_type=2, read_io_index=1,
                                    read_io_mask=0x0001)    # status reports DO[1]
    rig = fanuc_rig(msgspec.structs.replace(profile, fanuc=fanuc))
    try:
        rig.start()
        state = rig.run_until(lambda s: s["ticks"] > 50, 200)
        assert state["gripper"] == GripperState.OPEN             # DO[1] off at power-up
        rig.command(Verb.GRIPPER, 1.0)
        state = rig.run_until(gripper_is(GripperState.CLOSED), 500)
        assert state["gripper"] == GripperState.CLOSED
        assert rig.pipeline.client.latest.digital_input & 1      # in the status packet
        rig.command(Verb.GRIPPER, 0.0)
        state = rig.run_until(gripper_is(GripperState.OPEN), 500)
        assert state["gripper"] == GripperState.OPEN
        assert not rig.pipeline.client.latest.digital_input & 1
        assert rig.shut_down(3000) == LoopEnd.SHUTDOWN
    finally:
        rig.close()
    report = emulator.finish()
    assert report["io"]["2:1"] is False and report["alarms"] == []


# --- Kinova ---------------------------------------------------------------------------

@pytest.fixture
def kinova():
    from handover.rt_loop.kinova_pipeline import KinovaPipeline
    profile = load_profile("kinova_gen3_7dof")
    profile = msgspec.structs.replace(
        profile, kortex=msgspec.structs.replace(profile.kortex, backend="fake"))
    rig = Rig(profile, KinovaPipeline.from_profile(profile, load_robot(profile.robot.id)), 7)
    rig.start()
    yield rig
    rig.close()


def test_kinova_fingers_reach_the_commanded_opening_and_the_state_follows(kinova):
    fake = kinova.pipeline.backend
    stroke = kinova.pipeline.gripper.stroke_m
    assert stroke == pytest.approx(0.085)                       # Robotiq 2F-85
    state = kinova.run_until(lambda s: True, 1)
    assert state["gripper"] == GripperState.OPEN                # the fake starts open
    kinova.command(Verb.GRIPPER, 1.0)
    state = kinova.run_until(lambda s: s["gripper"] != GripperState.OPEN, 5)
    assert state["gripper"] == GripperState.UNKNOWN             # fingers on their way
    state = kinova.run_until(gripper_is(GripperState.CLOSED), 150)
    assert state["gripper"] == GripperState.CLOSED
    assert fake.gripper_opening == pytest.approx(0.0, abs=0.002)
    kinova.command(Verb.GRIPPER, 0.0)
    state = kinova.run_until(gripper_is(GripperState.OPEN), 150)
    assert state["gripper"] == GripperState.OPEN
    assert fake.gripper_opening == pytest.approx(stroke, abs=0.002)


def test_gripper_commands_are_refused_while_estopped_and_with_a_bad_argument(kinova):
    fake = kinova.pipeline.backend
    kinova.command(Verb.GRIPPER, 0.5)
    kinova.run_until(lambda s: True, 1)      # one command per tick: the slot holds the latest
    kinova.command(Verb.ESTOP)
    state = kinova.run_until(lambda s: s["motion"] == Motion.ESTOPPED, 5)
    assert state["motion"] == Motion.ESTOPPED
    kinova.command(Verb.GRIPPER, 1.0)
    kinova.run_until(lambda s: False, 10)
    assert fake.gripper_opening == pytest.approx(0.085)          # nothing moved
    texts = [e.text for e in kinova.bridge.events.drain() if e.kind == EventKind.REJECTED]
    assert any("arg = 0.5" in t for t in texts)
    assert any("ESTOPPED; reset first" in t for t in texts)


def test_a_grasp_that_stops_on_an_object_is_confirmed_closed():
    watch = _GripperWatch(0.085)
    watch.command(close=True, opening=0.085)
    assert watch.observe(0.085) == GripperState.UNKNOWN          # not moving yet: not stalled
    for opening in (0.07, 0.05, 0.035, 0.031):
        assert watch.observe(opening) == GripperState.UNKNOWN
    states = [watch.observe(0.031) for _ in range(3)]           # the object stops the fingers
    assert states == [GripperState.UNKNOWN, GripperState.UNKNOWN, GripperState.CLOSED]


# --- the daemon's side: rpc/gripper to the command slot, the state slot to RobotState -------

def test_the_gripper_rpc_reaches_the_rt_loop_and_its_state_comes_back():
    import asyncio

    from handover.daemon.handlers import Handlers
    from handover.daemon.rt_link import RtLink
    from handover.proto import codec
    from handover.proto.rpc import CommandReply, ErrorCode, ErrorReply, GripperRequest
    from handover.rt_loop.bridge import Lifecycle

    profile = load_profile("fanuc_lrmate200id7l")
    model = load_robot(profile.robot.id)
    bridge = Bridge.create(None, model.nq)
    link = RtLink(bridge, profile.rt.period)
    handlers = Handlers(profile, model, link, lambda event: None, lambda: (True, 1),
                        command_ack_timeout_s=1.0)

    def rt_state(motion: Motion, gripper: GripperState, ack: int) -> None:
        bridge.state.write(t_mono=time.monotonic(), lifecycle=int(Lifecycle.ACTIVE),
                           motion=int(motion), command_ack=ack, gripper=int(gripper),
                           min_distance=np.inf, human_age_s=np.inf)

    async def request_and_ack(close: bool):
        task = asyncio.create_task(handlers.handle_request(
            "gripper", codec.encode_request(GripperRequest(close=close))))
        await asyncio.sleep(0.05)
        bridge.command.read()
        command = bridge.command.value.copy()
        rt_state(Motion.IDLE, GripperState.CLOSED if close else GripperState.OPEN,
                 int(command["counter"]))           # the rt loop took it in
        return await task, command

    try:
        rt_state(Motion.IDLE, GripperState.UNKNOWN, 0)
        assert link.read_state().gripper is None
        reply, command = asyncio.run(request_and_ack(True))
        assert isinstance(reply, CommandReply) and reply.verb == "gripper"
        assert int(command["verb"]) == Verb.GRIPPER and float(command["arg"]) == 1.0
        assert link.read_state().gripper is True
        reply, command = asyncio.run(request_and_ack(False))
        assert float(command["arg"]) == 0.0 and link.read_state().gripper is False
        rt_state(Motion.ESTOPPED, GripperState.OPEN, reply.counter)
        refused = asyncio.run(handlers.handle_request(
            "gripper", codec.encode_request(GripperRequest(close=True))))
        assert isinstance(refused, ErrorReply) and refused.code == ErrorCode.INVALID_OPERATION
        bridge.command.read()
        assert int(bridge.command.value["counter"]) == reply.counter    # nothing sent
    finally:
        bridge.close()
        bridge.unlink()
