"""LinkRestorer: attempts on its own thread until a link comes back, handed over once;
new attempts after another loss; a link that comes back after shutdown is closed."""

from __future__ import annotations

import threading
import time

from handover.adapters.kortex.backend import KortexTimeout
from handover.adapters.kortex.relink import LinkRestorer


def _wait_for(predicate, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.002)


class Arm:
    """``attempt`` fails ``failures`` times (with ``error``), then returns a feedback;
    ``gate`` set means the attempt blocks until it is cleared."""

    def __init__(self, failures: int = 0, error: Exception | None = None) -> None:
        self.failures = failures
        self.error = error or KortexTimeout("Connect: no answer within 1000 ms")
        self.calls = 0
        self.closed = 0
        self.gate = threading.Event()
        self.gate.set()

    def attempt(self):
        self.calls += 1
        self.gate.wait()
        if self.failures:
            self.failures -= 1
            raise self.error
        return f"feedback {self.calls}"

    def abandon(self) -> None:
        self.closed += 1


def test_attempts_until_the_link_is_back_and_hands_it_over_once():
    arm = Arm(failures=3)
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    relink.start()
    _wait_for(lambda: not relink.running, "the link back")
    assert relink.attempts == 3 and relink.last_error.startswith("KortexTimeout: Connect")
    assert relink.take() == "feedback 4" and relink.take() is None
    assert arm.closed == 0


def test_a_link_lost_again_right_after_it_came_back_gets_new_attempts():
    arm = Arm()
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    relink.start()
    _wait_for(lambda: not relink.running, "the first link")
    assert relink.take() == "feedback 1"
    arm.failures = 2
    relink.start()                      # the tick lost the link again at once
    _wait_for(lambda: relink.take() == "feedback 4", "the second link")
    assert arm.calls == 4


def test_an_unexpected_error_is_retried_and_named():
    arm = Arm(failures=2, error=ValueError("7 is not a valid ArmState"))
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    relink.start()
    _wait_for(lambda: not relink.running, "the link back")
    assert relink.take() == "feedback 3"
    assert relink.last_error == "ValueError: 7 is not a valid ArmState"


def test_the_status_says_what_the_attempts_met():
    arm = Arm(failures=10_000)
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    assert relink.status() == "no reconnect attempt running"
    relink.start()
    _wait_for(lambda: relink.attempts >= 2, "two attempts")
    status = relink.status()
    assert status.startswith("reconnecting every 0.001 s (") and "attempts failed" in status
    assert status.endswith("the last: KortexTimeout: Connect: no answer within 1000 ms)")
    assert relink.close(5.0) and not relink.running


def test_a_link_that_comes_back_after_close_is_closed_not_handed_over():
    arm = Arm()
    arm.gate.clear()                    # the attempt hangs (a connect with no timeout)
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    relink.start()
    _wait_for(lambda: arm.calls == 1, "the attempt under way")
    assert not relink.close(0.01)       # still in flight
    arm.gate.set()                      # ... and then the arm answers
    _wait_for(lambda: arm.closed == 1, "the late link closed")
    assert relink.take() is None and not relink.running


def test_a_start_while_a_link_waits_to_be_taken_keeps_it():
    arm = Arm()
    relink = LinkRestorer(arm.attempt, 0.001, abandon=arm.abandon)
    relink.start()
    _wait_for(lambda: not relink.running, "the link back")
    relink.start()                      # e.g. a reset racing the tick that adopts it
    assert not relink.running and relink.take() == "feedback 1" and arm.calls == 1
