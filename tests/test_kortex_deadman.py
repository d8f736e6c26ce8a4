"""The client-side deadman, decided on a manual clock."""

import pytest

from handover.adapters.kortex.deadman import Deadman
from handover.adapters.kortex.fake import ManualClock


class Arm:
    def __init__(self, failures=0):
        self.stops = 0
        self.failures = failures

    def stop(self):
        if self.failures:
            self.failures -= 1
            raise ConnectionError("link down")
        self.stops += 1


def make(failures=0, timeout=0.1):
    clock = ManualClock(0.0)
    arm = Arm(failures)
    return Deadman(timeout, arm.stop, clock=clock), arm, clock


def test_trips_once_after_the_timeout_while_moving():
    dm, arm, clock = make()
    dm.kick(moving=True)
    clock.advance(0.1)
    assert not dm.check() and arm.stops == 0          # exactly at the timeout: still fine
    clock.advance(0.001)
    assert dm.check() and arm.stops == 1 and dm.tripped and dm.trips == 1
    clock.advance(1.0)
    assert not dm.check() and arm.stops == 1          # disarmed after the stop


def test_every_command_restarts_the_timeout():
    dm, arm, clock = make()
    for _ in range(50):
        dm.kick(moving=True)
        clock.advance(0.09)
        assert not dm.check()
    assert arm.stops == 0


def test_a_zero_command_or_stop_disarms_it():
    dm, arm, clock = make()
    dm.kick(moving=True)
    dm.kick(moving=False)
    clock.advance(10.0)
    assert not dm.check() and arm.stops == 0


def test_a_failed_stop_is_retried_until_it_gets_through():
    dm, arm, clock = make(failures=2)
    dm.kick(moving=True)
    clock.advance(0.2)
    assert not dm.check() and not dm.check()
    assert dm.stall_errors == 2 and dm.trips == 0 and not dm.tripped
    assert dm.check() and arm.stops == 1 and dm.trips == 1


def test_acknowledge_clears_the_latch():
    dm, arm, clock = make()
    dm.kick(moving=True)
    clock.advance(0.5)
    dm.check()
    dm.acknowledge()
    assert not dm.tripped and dm.trips == 1


def test_a_non_positive_timeout_is_refused():
    with pytest.raises(ValueError, match="> 0"):
        Deadman(0.0, lambda: None)
