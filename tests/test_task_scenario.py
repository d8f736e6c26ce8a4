"""Scenario files: the examples load, and every error names the file, line and field."""

from pathlib import Path

import pytest

from handover.errors import ConfigError
from handover.task import scenario as sc

EXAMPLES = sorted((Path(__file__).parent / "scenarios").glob("*.toml"))

GOOD = """\
robot = "fanuc_lrmate200id7l"
lighting = "dark"

[person]
position = [1.0, 0.1]
height_m = 1.8

[[objects]]
name = "drill"
position = [0.5, -0.3, 0.05]

[[timeline]]
action = "stand"
duration_s = 1.0

[[timeline]]
action = "walk"
to = [0.9, 0.0]
speed_mps = 0.5

[[timeline]]
action = "take"
object = "drill"
"""


def test_example_scenarios_load():
    assert len(EXAMPLES) >= 5
    for path in EXAMPLES:
        scenario = sc.load_scenario(path)
        assert scenario.robot in sc.ROBOTS
        assert scenario.timeline


def test_defaults_and_derived_values():
    s = sc.parse_scenario(GOOD)
    assert s.sensor == "realsense_openpose" and s.layout == "body_25"
    assert s.rate_hz == 30.0 and s.person.hand == "right"
    walk = s.timeline[1]
    assert isinstance(walk, sc.Walk)
    assert sc.action_duration(walk, s.person.position) == pytest.approx(
        ((1.0 - 0.9) ** 2 + 0.1 ** 2) ** 0.5 / 0.5)


def _error(text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        sc.parse_scenario(text, path="s.toml")
    return info.value


@pytest.mark.parametrize("old, new, field, line", [
    ('height_m = 1.8', 'height_m = 3.5', "person.height_m", 6),
    ('speed_mps = 0.5', 'speed_mps = "fast"', "timeline[1].speed_mps", 19),
    ('action = "walk"', 'action = "jump"', "timeline[1].action", 17),
    ('lighting = "dark"', 'lighting = "dim"', "lighting", 2),
    ('object = "drill"', 'object = "hammer"', "timeline[2].object", 23),
    ('height_m = 1.8', 'height_m = 1.8\nshoe_size = 44', "person.shoe_size", 7),
])
def test_errors_name_field_and_line(old, new, field, line):
    err = _error(GOOD.replace(old, new))
    assert err.field == field
    assert err.path == "s.toml"
    assert err.line == line
    assert f"s.toml:{line}" in str(err)


def test_missing_required_field_and_syntax_error():
    err = _error(GOOD.replace('to = [0.9, 0.0]\n', ''))
    assert err.field == "timeline[1].to" and err.line == 16
    err = _error(GOOD.replace('height_m = 1.8', 'height_m = = 1.8'))
    assert (err.line, err.column) == (6, 12)
    assert str(err) == "s.toml:6:12: not valid TOML: Invalid value"
    err = _error('lighting = "dark"\n[[timeline]]\naction = "stand"\n')
    assert err.field == "robot" and "missing required field `robot`" in str(err)


def test_cross_field_checks():
    err = _error(GOOD.replace('object = "drill"', 'object = "hammer"'))
    assert err.field == "timeline[2].object" and "unknown object 'hammer'" in str(err)
    # leaving is not the end: a later walk brings the person back into view
    back = sc.parse_scenario(GOOD + '\n[[timeline]]\naction = "leave"\nto = [2.0, 2.0]\n'
                             '\n[[timeline]]\naction = "walk"\nto = [0.9, 0.0]\n')
    assert [a.__struct_config__.tag for a in back.timeline][-2:] == ["leave", "walk"]
    err = _error(GOOD.replace('[person]', '[camera]\nposition = [1.0, 0.0, 0.5]\n'
                              'look_at = [1.0, 0.0, 0.5]\n\n[person]'))
    assert err.field == "camera.look_at"


def test_the_documented_example_is_valid():
    doc = (Path(__file__).parents[1] / "docs" / "scenarios.md").read_text()
    block = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    scenario = sc.parse_scenario(block)
    assert scenario.robot == "fanuc_lrmate200id7l" and len(scenario.timeline) == 6
