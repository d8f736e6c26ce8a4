"""`handover bench kinova`: a short run of both legs returns measured, consistent figures."""

import pytest

from handover.bench import kinova


@pytest.mark.integration
def test_short_bench_run_reports_both_legs():
    result = kinova.run(["--iterations", "40", "--seconds", "0.5", "--json"])
    for leg, n in (("in_process", 40), ("remote", 15)):
        r = result[leg]
        assert r["cycle"]["n"] == n and r["errors"] == 0
        assert r["cycle"]["median_us"] >= r["compute"]["median_us"] > 0
        assert r["cycle"]["period_us"] == pytest.approx(1e6 / 30)
        assert 0.0 <= r["ssa_active_fraction"] <= 1.0
    # crossing the process boundary costs two real round trips per cycle
    assert result["remote"]["feedback_round_trip"]["median_us"] > \
        result["in_process"]["feedback_round_trip"]["median_us"]
