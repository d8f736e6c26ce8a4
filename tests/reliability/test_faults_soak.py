"""Short smoke runs of the soak benchmark (the real one runs for minutes, outside CI).

``handover bench soak --mode goals --seconds 8`` cycles joint goals and
``handover bench soak --handovers 1`` runs one whole handover through the planner; each
brings the whole system up as processes and must report every figure it promises."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from handover.bench.reliability import record
from reliability.faults_support import LIMIT_ALARMS

pytestmark = [pytest.mark.integration, pytest.mark.timeout(200)]


def _soak(*options: str, timeout_s: float) -> dict:
    out = subprocess.run([sys.executable, "-m", "handover.clients.cli.main", "bench", "soak",
                          *options, "--sample-s", "2", "--json"],
                         capture_output=True, text=True, timeout=timeout_s)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stderr == ""                   # --json: no progress line
    return json.loads(out.stdout)


def _check_common_figures(result: dict, processes: tuple[str, ...]) -> None:
    assert not [a for a in result["alarms"]["controller"] if a in LIMIT_ALARMS]
    for process in processes:
        memory = result["memory"][process]
        assert memory["first_kb"] > 0 and memory["max_kb"] >= memory["first_kb"], process
    assert len(result["samples"]) >= 3
    wake = result["wake_latency"]
    assert 0 < wake["final_p50_us"] <= wake["final_p99_us"] <= wake["final_max_us"]
    assert result["missed_status_replies"]["statuses_sent"] > 0
    assert result["distance"]["min_m"] < 10.0      # a person was seen


def test_a_short_soak_cycles_goals_and_reports_its_figures():
    result = _soak("--mode", "goals", "--seconds", "8", timeout_s=110)
    cycles, memory = result["cycles"], result["memory"]
    record("soak", "soak-smoke", outcome=cycles["ended_by"], count=cycles["reached"],
           distance_breaches=result["distance"]["states_below_margin"], cycles=cycles,
           alarms=result["alarms"], memory=memory)
    assert result["mode"] == "goals" and result["handovers"]["run"] == 0
    assert cycles["reached"] >= 2
    assert "planner" not in memory
    _check_common_figures(result, ("daemon", "rt"))


# A whole handover cycle (~35 s with bring-up): in the full run (make reliability), where
# the soak belongs; CI keeps the goal-cycling smoke above and the demo's own cycle.
@pytest.mark.full_run
def test_a_short_soak_runs_a_handover_through_the_planner():
    result = _soak("--handovers", "1", timeout_s=180)
    handovers = result["handovers"]
    record("soak", "soak-handover-smoke", outcome=handovers["ended_by"],
           count=handovers["completed"],
           distance_breaches=result["distance"]["states_below_margin_outside_contact"],
           handovers=handovers, alarms=result["alarms"], memory=result["memory"])
    assert result["mode"] == "handovers" and result["cycles"] is None
    assert handovers["ended_by"] == "1 handovers", handovers
    assert handovers["completed"] == 1 and handovers["failed"] == 0
    durations = handovers["duration_s"]
    assert durations["median"] == durations["max"] == durations["all"][0] > 0
    assert result["alarms"] == {"controller": [], "events": []}
    _check_common_figures(result, ("daemon", "rt", "planner"))
