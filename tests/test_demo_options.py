"""``handover demo``'s options, checked before any process starts: the robot comes from
the scenario unless given, and a bad choice is named."""

from pathlib import Path

import pytest

from handover.clients.demo import DemoOptions
from handover.errors import ValidationError

SCENARIOS = Path(__file__).parent / "scenarios"


def test_without_robot_the_scenario_names_it():
    options = DemoOptions(scenario=SCENARIOS / "reach_across_deliver_kinova.toml").validate()
    assert options.robot == "kinova"
    assert DemoOptions(scenario=SCENARIOS / "lean_in_fanuc.toml").validate().robot == "fanuc"


def test_without_robot_or_scenario_the_demo_runs_the_fanuc():
    assert DemoOptions().validate().robot == "fanuc"


def test_a_missing_scenario_file_is_named(tmp_path):
    with pytest.raises(ValidationError, match="no such file"):
        DemoOptions(scenario=tmp_path / "nope.toml").validate()


def test_an_unknown_robot_is_refused_with_the_choices():
    with pytest.raises(ValidationError, match="is not one of fanuc, kinova"):
        DemoOptions(robot="ur5").validate()
