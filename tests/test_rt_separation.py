"""Speed and separation: the tracking speed scale falls with the distance to the person."""

import math

import pytest

from handover.rt_loop.separation import STEP, SeparationSpeed

SEPARATION = SeparationSpeed(margin_m=0.05, slow_m=0.5, min_scale=0.1)


def test_full_speed_from_the_slow_down_distance_on_and_with_nobody_there():
    assert SEPARATION.scale(0.5) == 1.0
    assert SEPARATION.scale(2.0) == 1.0
    assert SEPARATION.scale(math.inf) == 1.0


def test_the_scale_falls_linearly_to_the_minimum_at_the_margin_never_above_the_line():
    previous = 1.0
    for i in range(1, 46):
        d = 0.5 - i * 0.01
        scale = SEPARATION.scale(d)
        line = 0.1 + 0.9 * (d - 0.05) / 0.45
        assert scale <= line + 1e-9 and scale > line - STEP - 1e-9
        assert scale <= previous
        previous = scale
    assert SEPARATION.scale(0.05) == pytest.approx(0.1)


@pytest.mark.parametrize("d", [0.0, -0.2, math.nan, -math.inf])
def test_inside_the_margin_or_unknown_is_the_minimum(d):
    assert SEPARATION.scale(d) == pytest.approx(0.1)


def test_every_scale_it_returns_is_one_of_its_levels():
    levels = set(SEPARATION.levels())
    assert {SEPARATION.scale(i / 1000) for i in range(-100, 700)} <= levels
    assert min(levels) == pytest.approx(0.1) and max(levels) == 1.0


def test_off_when_the_slow_down_distance_is_not_outside_the_margin():
    off = SeparationSpeed(margin_m=0.05, slow_m=0.0, min_scale=0.1)
    assert not off.enabled and off.levels() == [1.0] and off.scale(0.0) == 1.0
