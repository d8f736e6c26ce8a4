"""The Kinova rt pipeline on the fake Gen3 in simulated time: what the goal asks of the PD.

The daemon caps a goal with contact parts (a delivery to the hand) by
``safety.contact_speed_scale``; the pipeline must hand that scale to the PD, or the arm
arrives at the hand at full speed.
"""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from handover.adapters.kortex.fake import FakeGen3, ManualClock
from handover.daemon.profile import load_profile
from handover.models import load_robot
from handover.rt_loop.kinova_pipeline import KinovaPipeline
from handover.rt_loop.pipeline import Mode, TickInputs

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


def _run(profile, model, speed_scale: float, seconds: float = 12.0):
    """Track GOAL at ``speed_scale``; (peak commanded joint speed per joint, reached)."""
    clock = ManualClock()
    arm = FakeGen3(START, clock=clock, sleep=clock.sleep)
    config = msgspec.structs.replace(profile.kortex, backend="fake")
    pipeline = KinovaPipeline(model, arm, config=config, tracking=profile.tracking,
                              safety=profile.safety, human_max_age_s=profile.rt.human_max_age_s)
    pipeline.activate()
    inputs = TickInputs(model.nq, 4)
    inputs.mode = Mode.TRACK
    inputs.goal_active = True
    inputs.goal_q[:] = GOAL
    inputs.speed_scale = speed_scale
    inputs.human_n = 1
    inputs.human_segments[0] = FAR_AWAY
    inputs.human_radii[0] = 0.15
    period = profile.rt.period
    peak = np.zeros(model.nq)
    reached = False
    for k in range(int(seconds / period)):
        t = clock()
        inputs.human_new = True                  # the person seen afresh every cycle
        inputs.human_t_capture = t
        pipeline.read(t, period)
        pipeline.update(t, period, inputs)
        pipeline.write(t, period)
        peak = np.maximum(peak, np.abs(pipeline.path.report.dq_command))
        reached = reached or pipeline.outputs.goal_reached
        clock.advance((k + 1) * period - clock())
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
