"""Contact mode in the rt loop against the FANUC emulator (a real UDP Stream Motion peer).

The test plays the daemon on the bridge: a goal that brings the tool next to a hand
capsule, sent once as a contact goal (the hand and forearm marked as its contact parts)
and once as an ordinary goal. The contact goal is reached and the arm settles there
(no fight between JSSA and the planner: velocity zero, no protective stop); the ordinary
goal is refused by the safety filter, which keeps the margin. A contact part placed where
the robot's forearm goes does not hold the arm (contact mode allows the receiving hand and
forearm to touch it, at a capped speed).
"""

from __future__ import annotations

import gc

import os
import time

import numpy as np
import pytest

from handover.models import load_robot
from handover.rt_loop.bridge import Bridge, EventKind, Motion
from handover.rt_loop.fanuc_pipeline import FanucPipeline
from handover.rt_loop.loop import LoopEnd, RtLoop

from rt_helpers import emulator  # noqa: F401 - a fixture
from test_rt_pipelines import make_loop, shut_down

pytestmark = pytest.mark.integration

GOAL = np.array([0.3, 0.2, -0.2, 0.0, -0.4, 0.3])
TORSO = [[1.2, 0.6, 0.0], [1.2, 0.6, 1.6]]        # the rest of the person, clear of the arm
HAND_RADIUS = 0.05
FOREARM_RADIUS = 0.05
GAP = 0.01                                         # hand surface to tool surface at GOAL (m)
CONTACT_SPEED = 0.2                                # the shipped safety.contact_speed_scale


def _unit(v):
    return v / np.linalg.norm(v)


def capsule_frame(model, q, capsule: int):
    """Segment, unit axis and a unit normal of robot capsule ``capsule`` at ``q``."""
    data = model.make_data()
    data.update(q)
    seg = data.capsule_segments[capsule].copy()
    axis = _unit(seg[1] - seg[0])
    normal = _unit(np.cross(axis, [0.0, 0.0, 1.0]))
    return seg, axis, normal


def hand_at_tool_tip(model):
    """Hand (index 1) just beyond the tool's tip at GOAL, across the tool axis, GAP from
    its surface; the forearm (index 2) behind it, away from the arm."""
    tool = model.tool_capsule_index
    seg, axis, normal = capsule_frame(model, GOAL, tool)
    centre = seg[1] + axis * (model.capsules[tool].radius + HAND_RADIUS + GAP)
    hand = [centre - 0.04 * normal, centre + 0.04 * normal]
    forearm = [hand[1] + 0.02 * normal, hand[1] + 0.25 * normal + 0.05 * axis]
    return hand, forearm


def hand_beside_forearm(model):
    """Hand (index 1) beside the link_4 capsule (the forearm) at GOAL, closer than the
    margin to it."""
    index = [c.name for c in model.capsules].index("link_4")
    seg, axis, normal = capsule_frame(model, GOAL, index)
    centre = seg.mean(axis=0) + normal * (model.capsules[index].radius + HAND_RADIUS + 0.02)
    hand = [centre - 0.04 * axis, centre + 0.04 * axis]
    forearm = [centre + 0.07 * normal, centre + 0.3 * normal]
    return hand, forearm


class Daemon:
    """The daemon's side of the bridge: heartbeat, one person, goals."""

    def __init__(self, bridge: Bridge, hand, forearm) -> None:
        self.bridge = bridge
        self.segments = np.zeros((bridge.max_human_capsules, 2, 3))
        self.segments[:3] = [TORSO, hand, forearm]
        self.radii = np.zeros(bridge.max_human_capsules)
        self.radii[:3] = [0.15, HAND_RADIUS, FOREARM_RADIUS]
        self.contact = np.zeros(bridge.max_human_capsules, dtype=bool)
        self.goal_id = 0

    def beat(self) -> None:
        self.bridge.daemon_heartbeat.write(t_mono=time.monotonic(), pid=os.getpid())
        self.bridge.human.write(t_capture_mono=time.monotonic(), n=3, segments=self.segments,
                                radii=self.radii, contact=self.contact)

    def goal(self, q, *, contact: bool) -> int:
        """A goal; with ``contact`` the hand and forearm are its contact parts."""
        self.goal_id += 1
        self.contact[1:3] = contact
        self.bridge.goal.write(goal_id=self.goal_id, t_mono=time.monotonic(),
                               q=np.asarray(q, float), speed_scale=CONTACT_SPEED,
                               contact=contact)
        return self.goal_id

    def state(self) -> dict:
        return self.bridge.state.snapshot()


def run(loop: RtLoop, daemon: Daemon, ticks: int, done=lambda s: False) -> list[dict]:
    """Tick ``ticks`` times (or until ``done``); every tick's state."""
    states = []
    for _ in range(ticks):
        daemon.beat()
        assert loop.tick() is None
        states.append(daemon.state())
        if done(states[-1]):
            break
    return states


def stop(loop: RtLoop, daemon: Daemon) -> None:
    """End the session the daemon's way (robot at rest, last data), so that no status
    goes unanswered while the test checks what it recorded."""
    end = shut_down(loop, daemon, 5000)
    assert end == LoopEnd.SHUTDOWN
    loop.end_session(end)


@pytest.fixture
def rig(emulator):  # noqa: F811 - the fixture imported above
    """(model, profile, pipeline, bridge, loop) on a running emulator; torn down after."""
    profile = emulator.profile()
    model = load_robot(profile.robot.id)
    pipeline = FanucPipeline.from_profile(profile, model)
    bridge, loop = make_loop(profile, pipeline, model, model.nq)
    # as in the rt process (rt_loop.realtime): no garbage-collector pause inside the loop;
    # a full collection of what earlier tests left took 46 ms here, six robot cycles
    gc.collect()
    gc.disable()
    pipeline.activate()
    loop.start()
    try:
        yield model, profile, pipeline, bridge, loop
    finally:
        gc.enable()
        pipeline.finish()
        bridge.close()
        bridge.unlink()
    report = emulator.finish()
    assert report["alarms"] == []


def test_a_contact_goal_reaches_the_hand_and_settles_there(rig):
    model, profile, pipeline, bridge, loop = rig
    margin = profile.safety.margin_m
    daemon = Daemon(bridge, *hand_at_tool_tip(model))
    gid = daemon.goal(GOAL, contact=True)
    states = run(loop, daemon, 12000, lambda s: s["goal_reached"] == 1)
    assert states[-1]["goal_reached"] == 1 and states[-1]["goal_id"] == gid
    held = run(loop, daemon, 500)                         # half a second at the hand
    stop(loop, daemon)
    final = held[-1]
    np.testing.assert_allclose(final["q"], GOAL, atol=profile.tracking.goal_tolerance_rad)
    assert np.abs(np.array([s["dq"] for s in held])).max() < 1e-5   # still: no swinging
    events = bridge.events.drain()
    assert final["motion"] == Motion.IDLE and final["contact"] == 1, events
    # the tool is at the hand, inside the margin; every other pair keeps it
    assert final["contact_distance"] == pytest.approx(GAP, abs=0.005)
    assert final["min_distance"] == pytest.approx(final["contact_distance"])
    assert min(s["body_distance"] for s in states + held) >= margin
    kinds = [e.kind for e in events]
    assert EventKind.PROTECTIVE_STOP not in kinds and EventKind.GOAL_REACHED in kinds


def test_the_same_goal_without_contact_parts_is_held_off_by_the_filter(rig):
    model, profile, pipeline, bridge, loop = rig
    margin = profile.safety.margin_m
    daemon = Daemon(bridge, *hand_at_tool_tip(model))
    daemon.goal(GOAL, contact=False)
    # at the margin after ~3500 ticks, then held off it for 3500 more (it slides along the
    # margin at up to 0.3 rad/s, the goal's pull against the filter, and never arrives)
    states = run(loop, daemon, 7000)
    stop(loop, daemon)
    final = states[-1]
    assert final["goal_reached"] == 0 and final["contact"] == 0
    assert np.abs(final["q"] - GOAL).max() > profile.tracking.goal_tolerance_rad
    closest = min(s["min_distance"] for s in states)
    assert margin - 0.002 <= closest < margin + 0.02      # stopped at the margin
    assert final["body_distance"] == final["min_distance"]


def test_a_contact_hand_beside_the_forearm_does_not_hold_the_arm(rig):
    """The receiving hand beside the forearm's place at the goal: contact mode lets the
    hand and forearm touch the robot (at the contact speed cap), so the goal is reached,
    without a protective stop."""
    model, profile, pipeline, bridge, loop = rig
    daemon = Daemon(bridge, *hand_beside_forearm(model))
    daemon.goal(GOAL, contact=True)
    states = run(loop, daemon, 12000, lambda s: s["goal_reached"] == 1)
    events = bridge.events.drain()
    stop(loop, daemon)
    final = states[-1]
    assert final["goal_reached"] == 1 and final["contact"] == 1
    assert final["min_distance"] < profile.safety.margin_m <= final["body_distance"]
    assert EventKind.PROTECTIVE_STOP not in [e.kind for e in events]
