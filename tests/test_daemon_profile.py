"""Robot profiles: the shipped files decode, and every mistake names file, line and field."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from handover.adapters.fanuc.config import FanucConfig
from handover.adapters.kortex.config import KortexConfig
from handover.daemon.profile import CONFIG_DIR, RobotProfile, load_profile
from handover.errors import ConfigError

FANUC = CONFIG_DIR / "fanuc_lrmate200id7l.toml"


@pytest.mark.parametrize("robot_id, name, adapter, rate", [
    ("fanuc_lrmate200id7l", "fanuc", FanucConfig, 125.0),
    ("kinova_gen3_7dof", "gen3", KortexConfig, 30.0),
])
def test_shipped_profiles_decode_with_their_adapter_section(robot_id, name, adapter, rate):
    profile = load_profile(robot_id)
    assert profile.robot.id == robot_id
    assert profile.name == name
    assert isinstance(profile.adapter, adapter)
    assert profile.state_rate_hz == rate
    assert not profile.zenoh.multicast_scouting
    assert Path(profile.zenoh.config_file).is_file()
    assert profile.rt.policy == "enforce"


def test_a_profile_survives_the_json_trip_to_the_rt_process():
    profile = load_profile("fanuc_lrmate200id7l")
    assert msgspec.json.decode(msgspec.json.encode(profile), type=RobotProfile) == profile


def test_robot_address_override_changes_only_the_adapter_address():
    profile = load_profile("kinova_gen3_7dof")
    moved = profile.with_robot_address("127.0.0.1")
    assert moved.kortex.address == "127.0.0.1"
    assert msgspec.structs.replace(moved.kortex, address=profile.kortex.address) == profile.kortex


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def _fanuc_with(tmp_path, old: str, new: str) -> Path:
    text = FANUC.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


def _line_with(path: Path, text: str) -> int:
    return next(i for i, l in enumerate(path.read_text().splitlines(), 1) if text in l)


def test_a_wrong_type_names_file_line_and_field(tmp_path):
    path = _fanuc_with(tmp_path, "margin_m = 0.05", 'margin_m = "five cm"')
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    line = next(i for i, l in enumerate(path.read_text().splitlines(), 1) if "five cm" in l)
    assert err.value.field == "safety.margin_m"
    assert err.value.line == line
    assert str(err.value).startswith(f"{path}:{line}: field 'safety.margin_m': Expected `float`")


def test_an_unknown_key_is_an_error_not_ignored(tmp_path):
    path = _fanuc_with(tmp_path, "eta = 0.1", "eta = 0.1\netta = 0.2")
    with pytest.raises(ConfigError, match="Object contains unknown field `etta`") as err:
        load_profile(path)
    line = _line_with(path, "etta = 0.2")
    assert (err.value.field, err.value.line) == ("safety.etta", line)   # the key's own line
    assert str(err.value).startswith(f"{path}:{line}: field 'safety.etta': ")


def test_a_toml_syntax_error_starts_with_file_line_and_column(tmp_path):
    path = _fanuc_with(tmp_path, "margin_m = 0.05", "margin_m = = 0.05")
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    line = _line_with(path, "margin_m = = 0.05")
    assert (err.value.line, err.value.column) == (line, 12)     # the second '='
    assert str(err.value) == f"{path}:{line}:12: not valid TOML: Invalid value"


def test_a_syntax_error_at_the_end_is_placed_where_the_text_ends(tmp_path):
    text = FANUC.read_text()
    path = _write(tmp_path, text + "extra = [1,\n")
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    assert (err.value.line, err.value.column) == (text.count("\n") + 2, 1)
    assert str(err.value).endswith(": not valid TOML: Invalid value")


def test_a_value_outside_its_bound_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="field 'safety.margin_m'.*>= 0.0"):
        load_profile(_fanuc_with(tmp_path, "margin_m = 0.05", "margin_m = -0.05"))
    with pytest.raises(ConfigError, match="field 'rt.human_max_age_s'"):
        load_profile(_fanuc_with(tmp_path, "human_max_age_s = 0.2", "human_max_age_s = 0.0"))
    # the hold cannot assume a body slower than ISO 13855's walking speed, nor coast for long
    with pytest.raises(ConfigError, match="field 'safety.human_speed_mps'.*>= 1.6"):
        load_profile(_fanuc_with(tmp_path, "human_speed_mps = 2.0", "human_speed_mps = 1.0"))
    with pytest.raises(ConfigError, match="field 'safety.keypoint_hold_s'.*<= 1.0"):
        load_profile(_fanuc_with(tmp_path, "keypoint_hold_s = 0.3", "keypoint_hold_s = 2.0"))


def test_a_slow_down_distance_inside_the_margin_is_refused(tmp_path):
    """Speed and separation must start slowing outside the margin (0 turns it off)."""
    path = _fanuc_with(tmp_path, "separation_slow_m = 0.5", "separation_slow_m = 0.04")
    with pytest.raises(ConfigError, match=r"robot.toml:[0-9]+: field .safety.separation_slow_m.*must exceed"):
        load_profile(path)


def test_a_separation_that_could_never_stop_is_refused(tmp_path):
    """The stopping model needs a deceleration (speed and separation would divide by 0)."""
    path = _fanuc_with(tmp_path, "separation_decel_mps2 = 2.0", "separation_decel_mps2 = 0.0")
    with pytest.raises(ConfigError, match="field 'safety.separation_decel_mps2'.*> 0"):
        load_profile(path)


def test_an_unknown_robot_lists_the_known_ones(tmp_path):
    path = _fanuc_with(tmp_path, 'id = "fanuc_lrmate200id7l"', 'id = "ur5e"')
    with pytest.raises(ConfigError, match="field 'robot.id'.*fanuc_lrmate200id7l.*kinova"):
        load_profile(path)


def test_the_adapter_section_must_match_the_robot(tmp_path):
    path = _write(tmp_path, '[robot]\nid = "fanuc_lrmate200id7l"\n[kortex]\nbackend = "fake"\n')
    with pytest.raises(ConfigError, match=r"needs a \[fanuc\] section"):
        load_profile(path)
    path = _write(tmp_path, FANUC.read_text() + '\n[kortex]\nbackend = "fake"\n')
    with pytest.raises(ConfigError, match=r"remove the \[kortex\] section"):
        load_profile(path)


def test_a_key_name_that_could_widen_a_subscription_is_refused(tmp_path):
    path = _fanuc_with(tmp_path, 'name = "fanuc"', 'name = "lab/*"')
    with pytest.raises(ConfigError, match="field 'robot.name'"):
        load_profile(path)


def test_the_gen3_is_tracked_by_pd_only(tmp_path):
    text = (CONFIG_DIR / "kinova_gen3_7dof.toml").read_text().replace('planner = "pd"',
                                                                       'planner = "ruckig"')
    with pytest.raises(ConfigError, match="field 'tracking.planner'"):
        load_profile(_write(tmp_path, text))


def test_a_missing_zenoh_config_file_is_named(tmp_path):
    path = _fanuc_with(tmp_path, 'config_file = "../zenoh/loopback.json5"',
                       'config_file = "nowhere.json5"')
    with pytest.raises(ConfigError, match="nowhere.json5 does not exist"):
        load_profile(path)


def test_an_unknown_profile_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="shipped: fanuc_lrmate200id7l, kinova_gen3_7dof"):
        load_profile("no_such_robot")


def test_not_toml_is_a_config_error(tmp_path):
    path = _write(tmp_path, "[robot\nid = 1\n")
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    assert str(err.value) == (f"{path}:1:7: not valid TOML: Expected ']' at the end of a "
                              f"table declaration")


@pytest.mark.parametrize("old, new, expected", [
    ("margin_m = 0.05", "margin_m = = 0.05", ":{line}:12: not valid TOML: Invalid value"),
    ("margin_m = 0.05", 'margin_m = "five cm"',
     ":{line}: field 'safety.margin_m': Expected `float`, got `str`"),
])
def test_the_daemon_refuses_a_broken_profile_in_one_line(tmp_path, old, new, expected):
    path = _fanuc_with(tmp_path, old, new)
    done = subprocess.run([sys.executable, "-m", "handover", "daemon", "--profile", str(path),
                           "--allow-non-rt"], capture_output=True, text=True, timeout=60)
    line = _line_with(path, new)
    assert done.returncode == 2
    assert done.stderr == f"handover daemon: error: {path}{expected.format(line=line)}\n"
