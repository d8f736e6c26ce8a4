"""The Kinova rt pipeline on the fake Gen3 in simulated time: what the goal asks of the PD,
and a lost link.

The daemon caps a goal with contact parts (a delivery to the hand) by
``safety.contact_speed_scale``; the pipeline must hand that scale to the PD, or the arm
arrives at the hand at full speed.

A lost link must be one fault, not an error every tick (the rt loop ends after a few);
a new link, tried on the relink thread, must stop the arm before anything else, and the
fault must wait for ``reset``.
"""

from __future__ import annotations

import time

import msgspec
import numpy as np
import pytest

from handover.adapters.kortex.fake import FakeGen3, ManualClock
from handover.daemon.profile import load_profile
from handover.models import load_robot
from handover.rt_loop.kinova_pipeline import KinovaPipeline
from handover.rt_loop.pipeline import Mode, Result, TickInputs

START = np.array([0.0, 0.35, 0.0, 2.0, 0.0, 0.8, 1.57])
GOAL = START + np.array([0.8, 0.0, 0.0, -0.6, 0.0, 0.0, 0.0])
FAR_AWAY = [[2.0, 1.0, 0.0], [2.0, 1.0, 1.6]]     # a person standing clear of the arm


@pytest.fixture(scope="module")
def profile():
    return load_profile("kinova_gen3_7dof")


@pytest.fixture(scope="module")
def model(profile):
    return load_robot(profile.robot.id, capsule_set=profile.robot.capsule_set,
                      tool=profile.robot.tool)


def _make(profile, model, speed_scale: float = 1.0, person=FAR_AWAY, **kortex):
    """A pipeline on a fake Gen3 in simulated time, tracking GOAL with a person far away.
    An injected timeout costs no simulated time: the relink thread makes calls that time
    out while the test owns the clock."""
    clock = ManualClock()
    arm = FakeGen3(START, clock=clock, sleep=lambda s: None)
    config = msgspec.structs.replace(profile.kortex, backend="fake", **kortex)
    pipeline = KinovaPipeline(model, arm, config=config, tracking=profile.tracking,
                              safety=profile.safety, human_max_age_s=profile.rt.human_max_age_s)
    pipeline.activate()
    inputs = TickInputs(model.nq, 4)
    inputs.mode = Mode.TRACK
    inputs.goal_active = True
    inputs.goal_q[:] = GOAL
    inputs.speed_scale = speed_scale
    inputs.human_n = 1
    inputs.human_segments[0] = person
    inputs.human_radii[0] = 0.15
    return pipeline, arm, clock, inputs


def _tick(pipeline, clock, inputs, period) -> list[Result]:
    """One period, stage by stage as the rt loop runs them (a failed stage ends it)."""
    t = clock()
    inputs.human_new = True                  # the person seen afresh every cycle
    inputs.human_t_capture = t
    results = [pipeline.read(t, period)]
    if results[-1] == Result.OK:
        results.append(pipeline.update(t, period, inputs))
    if results[-1] == Result.OK:
        results.append(pipeline.write(t, period))
    clock.advance(period)
    return results


def _run(profile, model, speed_scale: float, seconds: float = 12.0, person=FAR_AWAY):
    """Track GOAL at ``speed_scale``; (peak commanded joint speed per joint, reached)."""
    pipeline, arm, clock, inputs = _make(profile, model, speed_scale, person)
    period = profile.rt.period
    peak = np.zeros(model.nq)
    reached = False
    for _ in range(int(seconds / period)):
        _tick(pipeline, clock, inputs, period)
        peak = np.maximum(peak, np.abs(pipeline.path.report.dq_command))
        reached = reached or pipeline.outputs.goal_reached
    pipeline.finish()
    return peak, reached, pipeline.path.limits.v_max


def test_the_goal_speed_scale_caps_the_approach_and_the_goal_is_still_reached(profile, model):
    peak, reached, v_max = _run(profile, model, 0.3)
    assert reached
    assert np.all(peak <= 0.3 * v_max + 1e-9)
    assert peak[0] > 0.9 * 0.3 * v_max[0]        # the cap, not a slower PD, bounds it


def test_a_full_speed_goal_goes_faster_than_the_contact_cap(profile, model):
    peak, reached, v_max = _run(profile, model, 1.0)
    assert reached
    assert peak[0] > 0.3 * v_max[0] * 1.5


def test_near_the_person_speed_and_separation_slows_the_approach(profile, model):
    """With ``separation_slow_m`` set, a person near the links that move lowers the goal's
    speed scale (the SSA still evades at the full limits); the goal is still reached."""
    safety = msgspec.structs.replace(profile.safety, separation_slow_m=2.0,
                                     separation_min_scale=0.1)
    near = msgspec.structs.replace(profile, safety=safety)
    nearby = [[0.5, 0.0, 0.0], [0.5, 0.0, 1.6]]     # standing close in front of the arm
    slowed, reached_slowed, _ = _run(near, model, 1.0, seconds=30.0, person=nearby)
    off, reached_off, _ = _run(profile, model, 1.0, seconds=30.0, person=nearby)  # shipped: off
    assert reached_slowed and reached_off
    assert slowed[0] < 0.7 * off[0]


def _wait_for(predicate, what: str, timeout_s: float = 10.0) -> None:
    """The relink thread runs in real time while the test owns the arm's clock."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def _lose_the_link(profile, model, failing_connects: int):
    """A pipeline 15 ticks into GOAL whose link then drops, with the next
    ``failing_connects`` connects timing out; returns it after the losing tick, with the
    counts of the arm's calls and of its Stops before that tick."""
    pipeline, arm, clock, inputs = _make(profile, model, reconnect_interval_s=0.01)
    period = profile.rt.period
    for _ in range(15):
        _tick(pipeline, clock, inputs, period)
    arm.inject_timeouts(failing_connects, calls=("connect",))
    arm.inject_disconnect()
    before = len(arm.calls), arm.stops
    assert _tick(pipeline, clock, inputs, period) == [Result.ERROR]
    assert "KortexDisconnected" in pipeline.outputs.fault_text
    return pipeline, arm, clock, inputs, period, before


def test_a_lost_link_faults_once_and_holds_quietly_while_the_arm_cannot_be_reached(
        profile, model):
    # nothing answers a new link
    pipeline, arm, clock, inputs, period, (before, _) = _lose_the_link(profile, model, 10_000)
    inputs.mode = Mode.HOLD                  # what the supervisor does on the FAULT
    for _ in range(30):
        assert _tick(pipeline, clock, inputs, period) == [Result.OK] * 3
        assert not pipeline.outputs.at_rest  # unknown: the arm may run its last speeds
        assert not pipeline.outputs.reachable
    _wait_for(lambda: pipeline.relink.attempts >= 3, "three reconnect attempts")
    # the losing tick's feedback and Stop, then only the attempts call the arm
    assert arm.calls[before:before + 2] == ["refresh_feedback", "stop"]
    assert set(arm.calls[before + 2:]) == {"connect"}
    refusal = pipeline.reset()
    assert refusal.startswith("the arm cannot be reached: reconnecting every 0.01 s")
    assert "KortexTimeout" in refusal, refusal
    pipeline.finish()                        # stops the attempts; only closes the backend
    assert not pipeline.relink.running and not arm.connected


def test_a_new_link_stops_the_arm_at_once_and_the_fault_waits_for_the_reset(profile, model):
    # the first three attempts fail
    pipeline, arm, clock, inputs, period, (_, stops) = _lose_the_link(profile, model, 3)
    inputs.mode = Mode.HOLD
    _wait_for(lambda: not pipeline.relink.running, "the link back")
    assert pipeline.relink.attempts == 3
    assert arm.stops == stops + 1 and arm.calls[-2:] == ["stop", "refresh_feedback"]
    assert not pipeline.path.link_up         # the tick adopts it, not the thread
    for _ in range(90):                      # the PD damps out what the Stop left
        assert _tick(pipeline, clock, inputs, period) == [Result.OK] * 3
    assert pipeline.path.link_up
    assert pipeline.outputs.at_rest and not pipeline.outputs.goal_reached
    assert pipeline.reset() is None and arm.calls[-1] == "clear_faults"
    inputs.mode = Mode.TRACK                 # a new goal after the reset
    reached = False
    for _ in range(int(12.0 / period)):
        _tick(pipeline, clock, inputs, period)
        reached = reached or pipeline.outputs.goal_reached
    assert reached
    pipeline.finish()


def test_an_estop_over_a_lost_link_is_sent_once_the_link_is_back(profile, model):
    pipeline, arm, clock, inputs, period, (before, _) = _lose_the_link(profile, model, 3)
    inputs.mode = Mode.ESTOP
    _wait_for(lambda: not pipeline.relink.running, "the link back")
    assert "emergency_stop" not in arm.calls
    for _ in range(5):
        assert _tick(pipeline, clock, inputs, period) == [Result.OK] * 3
    new_link = arm.calls[before:][arm.calls[before:].index("connect"):]
    assert new_link.count("emergency_stop") == 1
    assert new_link.index("stop") < new_link.index("emergency_stop")   # its Stop first
    assert pipeline.reset() is None and arm.calls[-1] == "clear_faults"
    pipeline.finish()


def test_an_estop_the_arm_does_not_answer_is_a_fault_a_stop_and_a_retry(profile, model):
    pipeline, arm, clock, inputs = _make(profile, model)
    period = profile.rt.period
    for _ in range(15):
        _tick(pipeline, clock, inputs, period)
    arm.inject_timeouts(1, calls=("emergency_stop",))
    inputs.mode = Mode.ESTOP
    stops = arm.stops
    assert _tick(pipeline, clock, inputs, period) == [Result.OK, Result.ERROR]
    text = pipeline.outputs.fault_text
    assert text.startswith("the arm's emergency stop failed: KortexTimeout"), text
    assert text.endswith("stopped instead") and arm.stops == stops + 1
    assert _tick(pipeline, clock, inputs, period) == [Result.OK] * 3
    assert arm.calls.count("emergency_stop") == 2 and arm.arm_state.name == "IN_FAULT"
    pipeline.finish()
