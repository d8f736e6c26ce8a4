"""Limit tables (interpolation by speed stage and payload), finite differences, flange FK, profile."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handover.adapters.fanuc.codec import LimitKind
from handover.adapters.fanuc.config import FanucConfig, load_fanuc_config
from handover.adapters.fanuc.limits import (STAGES, LimitTables, MotionHistory,
                                            flange_position_m, flange_speed_mm_s,
                                            lrmate_assumed_tables)
from handover.errors import ConfigError

PROFILE = Path(__file__).resolve().parents[1] / "deploy" / "config" / "fanuc_lrmate200id7l.toml"


def ramp_tables() -> LimitTables:
    """One axis; limit = 100 - column index (stage k), no payload = 2x max payload."""
    mx = np.zeros((3, 1, STAGES))
    mx[:, 0, :] = 100.0 - np.arange(STAGES)
    return LimitTables(2000.0, 2 * mx, mx)


def test_interpolation_by_speed_stage():
    t = ramp_tables()
    assert t.at(0.0)[0, 0] == 100.0                  # below the first stage: column 0
    assert t.at(100.0)[0, 0] == 100.0                # 5 % of Vmax = stage 1
    assert t.at(150.0)[0, 0] == pytest.approx(99.5)  # halfway to stage 2
    assert t.at(2000.0)[0, 0] == pytest.approx(81.0)
    assert t.at(2200.0)[0, 0] == pytest.approx(79.0)  # extrapolated above Vmax


def test_interpolation_by_payload():
    t = ramp_tables()
    assert t.at(100.0, payload_fraction=0.0)[0, 0] == 200.0
    assert t.at(100.0, payload_fraction=0.5)[0, 0] == 150.0
    assert t.at(100.0, payload_fraction=1.0)[0, 0] == 100.0


def test_lowest_up_to_is_the_minimum_over_the_speed_range():
    mx = np.zeros((3, 1, STAGES))
    mx[:, 0, :] = 50.0
    mx[:, 0, 5] = 10.0                               # a dip at stage 6 (600 mm/s)
    t = LimitTables(2000.0, mx, mx)
    assert t.at(300.0)[0, 0] == 50.0
    assert t.lowest_up_to(300.0)[0, 0] == 50.0
    assert t.lowest_up_to(700.0)[0, 0] == 10.0
    assert t.at(650.0)[0, 0] == 30.0


def test_threshold_response_round_trip_through_tables():
    t = lrmate_assumed_tables()
    responses = {(a, int(k)): t.response(a, int(k)) for a in range(1, 7) for k in LimitKind}
    back = LimitTables.from_responses(responses, 6)
    np.testing.assert_allclose(back.max_payload, t.max_payload)
    assert back.vmax_mm_s == 2000.0


def test_assumed_lrmate_tables_use_the_published_figures():
    t = lrmate_assumed_tables()
    at_vmax = t.at(2000.0, payload_fraction=1.0)
    np.testing.assert_allclose(at_vmax[LimitKind.VELOCITY], [370, 310, 410, 550, 545, 1000])
    np.testing.assert_allclose(at_vmax[LimitKind.ACCELERATION], [770, 645, 1025, 2022, 2128, 1785])
    np.testing.assert_allclose(at_vmax[LimitKind.JERK], [3211, 2690, 5125, 14868, 16632, 6377])
    assert np.all(t.at(0.0) >= at_vmax)


def test_motion_history_finite_differences():
    h = MotionHistory(1, 0.01)
    h.reset(np.zeros(1))
    v, a, j = h.derivatives(np.array([0.001]))[:, 0]
    assert (v, a, j) == pytest.approx((0.1, 10.0, 1000.0))
    h.push(np.array([0.001]))
    assert h.check(np.array([0.002]), np.full((3, 1), 1e9)) is None
    violation = h.check(np.array([0.010]), np.array([[1e9], [1e9], [1000.0]]))
    assert violation.kind == "jerk" and violation.axis == 1 and violation.value > 1000


def test_flange_position_matches_the_urdf_at_zero():
    np.testing.assert_allclose(flange_position_m(np.zeros(6)), [0.550, 0.0, 0.805], atol=1e-12)
    # J1 at 90 deg swings the flange onto +y; 0.01 deg in 8 ms at 0.55 m = 12 mm/s.
    np.testing.assert_allclose(flange_position_m(np.array([np.pi / 2, 0, 0, 0, 0, 0])),
                               [0.0, 0.550, 0.805], atol=1e-12)
    speed = flange_speed_mm_s(np.zeros(6), np.array([0.01, 0, 0, 0, 0, 0]), 0.008)
    assert speed == pytest.approx(0.550 * np.deg2rad(0.01) * 1000 / 0.008, rel=1e-6)


def test_profile_loads_and_the_client_bounds_sit_below_the_controller():
    cfg = load_fanuc_config(PROFILE)
    assert (cfg.address, cfg.port, cfg.period_ms) == ("192.168.1.100", 60015, 8)
    lowest = lrmate_assumed_tables().lowest_up_to(2000.0, cfg.payload_fraction)
    own = np.rad2deg([cfg.velocity_limit, cfg.acceleration_limit, cfg.jerk_limit])
    assert np.all(own < lowest)


def test_profile_errors_name_the_field_and_range(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PROFILE.read_text().replace("period_ms = 8", "period_ms = 5"))
    with pytest.raises(ConfigError, match=r"fanuc.period_ms.*5 is outside \{4, 8\}"):
        load_fanuc_config(bad)
    with pytest.raises(ConfigError, match="fanuc.velocity_limit"):
        FanucConfig(velocity_limit=[1.0] * 5).validate()


@pytest.mark.parametrize("old, new, expected", [
    ("period_ms = 8", "period_ms = 5", ": field 'fanuc.period_ms': 5 is outside {4, 8}"),
    ("period_ms = 8", "period_ms = 8.5", ": field 'fanuc.period_ms': Expected `int`, got `float`"),
    ("period_ms = 8", "period_ms = = 8", ":13: not valid TOML: Invalid value"),   # second '='
])
def test_profile_errors_name_the_line(tmp_path, old, new, expected):
    bad = tmp_path / "bad.toml"
    text = PROFILE.read_text()
    assert old in text
    bad.write_text(text.replace(old, new, 1))
    line = next(i for i, l in enumerate(bad.read_text().splitlines(), 1) if l.startswith(new))
    with pytest.raises(ConfigError) as err:
        load_fanuc_config(bad)
    assert str(err.value).startswith(f"{bad}:{line}{expected}")


def test_lowest_up_to_matches_a_brute_force_minimum():
    rng = np.random.default_rng(4)
    mx = rng.uniform(10, 100, size=(3, 2, STAGES))
    t = LimitTables(2000.0, mx * 1.5, mx)
    for speed in rng.uniform(0, 2400, size=40):
        stages = np.arange(1, STAGES + 1) * 100.0
        grid = np.concatenate([np.linspace(0, speed, 50), stages[stages < speed]])
        brute = np.min([t.at(s, 0.3) for s in grid], axis=0)
        np.testing.assert_allclose(t.lowest_up_to(speed, 0.3), brute, rtol=1e-12)
