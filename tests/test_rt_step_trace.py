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
        "seq 3 brake: q +3.000000 dq +0.3000 ddq +0.030 jerk -3.00; "
        "seq 4 track: q +4.000000 dq +0.4000 ddq +0.040 jerk -4.00; "
        "seq 5 brake: q +5.000000 dq +0.5000 ddq +0.050 jerk -5.00")
    assert trace.describe().endswith("seq 5 brake: jerk -5.00 -5.00")
