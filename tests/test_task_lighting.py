"""g(): eq. 3 of the paper, and experiment E1 (bright vs dark, same robot and person)."""

from pathlib import Path

import numpy as np
import pytest

from handover.errors import ValidationError
from handover.task.lighting import (GoalUnavailable, LightingParams, adapt_goal,
                                    away_from_human, nominal_goal)
from handover.task.scenario import load_scenario
from handover.task.sim_human import SimulatedPerson
from handover.task.skeleton import SkeletonFrame, StdTracker, keypoint_names

SCENARIOS = Path(__file__).parent / "scenarios"
LAM = (2.0, 2.0, 2.0)


def _frame(std_wrist=(0.01, 0.02, 0.03), wrist=(0.6, -0.2, 0.3), conf=0.9):
    names = keypoint_names("body_25")
    pos = np.full((len(names), 3), np.nan)
    pos[names.index("Neck")] = (1.0, 0.0, 0.6)
    pos[names.index("MidHip")] = (1.0, 0.0, 0.0)
    pos[names.index("RWrist")] = wrist
    std = np.full((len(names), 3), np.nan)
    std[names.index("RWrist")] = std_wrist
    confidence = np.where(np.isfinite(pos[:, 0]), conf, 0.0)
    return SkeletonFrame("body_25", pos, confidence, np.isfinite(pos[:, 0]), 0.0, 0, "t",
                         std=std)


def test_eq3_offset_is_lambda_sigma_along_u_safe():
    params = LightingParams(lam=(1.0, 2.0, 3.0), u_safe=(0.0, 1.0, 1.0))
    g = adapt_goal(_frame(), params)
    u = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
    np.testing.assert_allclose(g.offset, np.array([1.0, 2.0, 3.0]) * [0.01, 0.02, 0.03] * u)
    np.testing.assert_allclose(g.position, g.nominal + g.offset)
    # nominal: 0.10 m from the wrist, horizontally toward the robot's base axis
    wrist = np.array([0.6, -0.2, 0.3])
    toward = -np.array([0.6, -0.2, 0.0]) / np.linalg.norm([0.6, -0.2])
    np.testing.assert_allclose(g.nominal, wrist + 0.1 * toward)
    assert not g.saturated


def test_default_u_safe_points_away_from_the_trunk():
    g = adapt_goal(_frame(), LightingParams())
    closest = np.array([1.0, 0.0, g.nominal[2]])          # on the Neck-MidHip axis
    expected = (g.nominal - closest) / np.linalg.norm(g.nominal - closest)
    np.testing.assert_allclose(g.u_safe, expected)
    assert g.u_safe[0] < 0                                 # toward the robot


def test_offset_is_bounded():
    g = adapt_goal(_frame(std_wrist=(0.5, 0.5, 0.5)), LightingParams(max_offset_m=0.1))
    assert np.linalg.norm(g.offset) == pytest.approx(0.1)
    assert g.saturated


def test_no_goal_without_a_usable_wrist():
    with pytest.raises(GoalUnavailable, match="not detected"):
        adapt_goal(_frame(conf=0.1))
    with pytest.raises(GoalUnavailable, match="not known yet"):
        adapt_goal(_frame(std_wrist=(np.nan,) * 3))
    frame = _frame()
    no_trunk = SkeletonFrame("body_25", np.where(np.arange(25)[:, None] == 4, frame.positions,
                                                 np.nan), frame.confidence, frame.valid, 0.0, 0,
                             "t", std=frame.std)
    assert away_from_human(no_trunk, np.zeros(3)) is None
    with pytest.raises(GoalUnavailable, match="u_safe"):
        adapt_goal(no_trunk)


def test_parameters_are_validated():
    with pytest.raises(ValidationError, match="lambda"):
        LightingParams(lam=(1.0, -1.0, 1.0))
    with pytest.raises(ValidationError, match="u_safe"):
        LightingParams(u_safe=(0.0, 0.0, 0.0))
    with pytest.raises(ValidationError, match="max_offset_m"):
        LightingParams(max_offset_m=0.0)


def _deliveries(lighting: str):
    """Every goal g() gives while the person holds the hand out, plus the model's
    prediction lambda .* sigma_Table1 .* u_safe for that person."""
    person = SimulatedPerson(load_scenario(SCENARIOS / f"e1_kinova_{lighting}.toml"))
    tracker = StdTracker(person.layout)
    params = LightingParams(lam=LAM)
    offsets, distances = [], []
    for frame in person.frames():
        tracked = tracker.update(frame)
        if frame.capture_time < 3.0:       # the hand is still moving out before
            continue
        try:
            goal = adapt_goal(tracked, params)
        except GoalUnavailable:
            continue
        offsets.append(goal.offset)
        distances.append(np.linalg.norm(goal.position - person.hand_position(frame.capture_time)))
    kp, _ = person.truth(6.0)
    truth = SkeletonFrame(person.layout, kp, np.ones(len(kp)), np.ones(len(kp), bool), 6.0, 0,
                          "truth")
    wrist = person.hand_position(6.0)
    u = away_from_human(truth, nominal_goal(wrist, params))
    predicted = np.array(LAM) * person.expected_std_base() * u
    return np.array(offsets), np.array(distances), predicted


def test_e1_dark_delivers_further_from_the_hand_by_lambda_sigma():
    bright_off, bright_dist, bright_pred = _deliveries("bright")
    dark_off, dark_dist, dark_pred = _deliveries("dark")
    assert len(bright_off) > 250 and len(dark_off) > 200    # dropouts cost some frames
    # the mean push-away equals the model's lambda * sigma (Table 1) along u_safe
    for off, pred in ((bright_off, bright_pred), (dark_off, dark_pred)):
        mean = off.mean(axis=0)
        assert np.linalg.norm(mean - pred) < 0.15 * np.linalg.norm(pred) + 1e-3
        assert mean @ pred / (np.linalg.norm(mean) * np.linalg.norm(pred)) > 0.97
    # bright: sub-centimetre, i.e. delivered at the hand (0.10 m nominal offset)
    assert np.linalg.norm(bright_pred) < 0.015
    assert np.median(bright_dist) == pytest.approx(0.10 + np.linalg.norm(bright_pred), abs=0.01)
    # dark: further from the hand by the predicted difference
    extra = np.median(dark_dist) - np.median(bright_dist)
    assert extra == pytest.approx(np.linalg.norm(dark_pred) - np.linalg.norm(bright_pred),
                                  rel=0.2)
    assert extra > 0.1
