"""A short smoke run of the soak benchmark (the real one runs for minutes, outside CI):
``handover bench soak --seconds 8 --json`` brings the whole system up as processes,
cycles goals, and reports every figure it promises."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from handover.bench.reliability import record
from reliability.faults_support import LIMIT_ALARMS

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def test_a_short_soak_cycles_goals_and_reports_its_figures():
    out = subprocess.run([sys.executable, "-m", "handover.clients.cli.main", "bench", "soak",
                          "--seconds", "8", "--sample-s", "2", "--json"],
                         capture_output=True, text=True, timeout=110)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout)
    cycles, memory = result["cycles"], result["memory"]
    record("soak", "soak-smoke", outcome=cycles["ended_by"], count=cycles["reached"],
           distance_breaches=result["distance"]["states_below_margin"], cycles=cycles,
           alarms=result["alarms"], memory=memory)
    assert cycles["reached"] >= 2
    assert not [a for a in result["alarms"]["controller"] if a in LIMIT_ALARMS]
    for process in ("daemon", "rt"):
        assert memory[process]["first_kb"] > 0 and memory[process]["max_kb"] > 0
    assert len(result["samples"]) >= 3
    assert result["wake_latency"]["final_p99_us"] > 0
    assert result["missed_status_replies"]["statuses_sent"] > 0
    assert result["distance"]["min_m"] < 10.0      # a person was seen
