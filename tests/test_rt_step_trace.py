"""StepTrace keeps the last few control steps, oldest first, for a refused command."""

import numpy as np

from handover.rt_loop.step_trace import StepTrace


def test_the_trace_keeps_the_last_steps_oldest_first():
    trace = StepTrace(2, depth=3)
    assert trace.describe() == "no step recorded"
    for seq in range(1, 6):
        z = np.full(2, float(seq))
        trace.record(seq, "brake" if seq % 2 else "track", z, z / 10, z / 100, -z)
    assert trace.describe(joint=1) == (
        "seq 3 brake: q +3.000000000 dq +0.30000 ddq +0.0300 jerk -3.00; "
        "seq 4 track: q +4.000000000 dq +0.40000 ddq +0.0400 jerk -4.00; "
        "seq 5 brake: q +5.000000000 dq +0.50000 ddq +0.0500 jerk -5.00")
    assert trace.describe().endswith("seq 5 brake: jerk -5.00 -5.00")
    assert trace.describe(until=4).endswith("seq 4 track: jerk -4.00 -4.00")


def test_a_pair_gives_the_difference_of_two_joints():
    trace = StepTrace(3)
    trace.record(7, "track", np.array([0.0, 0.25, -1.0]), np.array([0.0, 1.0, 3.0]),
                 np.zeros(3), np.array([0.0, 10.0, 4.0]))
    assert trace.describe(pair=(2, 1)) == (
        "seq 7 track: q -1.250000000 dq +2.00000 ddq +0.0000 jerk -6.00")


def test_dropped_steps_never_sent_are_replaced_by_the_ones_recorded_after():
    """A refused command: its step and the catch-up after it were never sent; the brake's
    steps for the same seqs take their place, and a wrapped ring shows no stale slot."""
    trace = StepTrace(1, depth=3)
    for seq in range(1, 6):
        trace.record(seq, "track", np.full(1, seq), np.zeros(1), np.zeros(1), np.zeros(1))
    trace.drop(2)                                   # seqs 4 and 5 never left
    assert trace.describe() == "seq 3 track: jerk +0.00"
    trace.record(4, "brake", np.full(1, 4.5), np.zeros(1), np.zeros(1), np.ones(1))
    assert trace.describe(until=4) == "seq 3 track: jerk +0.00; seq 4 brake: jerk +1.00"
    trace.drop(10)
    assert trace.describe() == "no step recorded"
