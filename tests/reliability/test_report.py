"""The reliability report: records appended by tests, per-test outcomes, totals, the bar."""

from __future__ import annotations

import json

from handover.bench import reliability as rel


def test_record_appends_one_line_per_call_and_nothing_outside_the_runner(tmp_path,
                                                                         monkeypatch):
    path = tmp_path / "records.jsonl"
    monkeypatch.delenv(rel.RECORD_ENV, raising=False)
    rel.record("fault", "ignored", outcome="completed")
    assert not path.exists()
    monkeypatch.setenv(rel.RECORD_ENV, str(path))
    rel.record("bad_input", "rpc/move", outcome="refused", count=300, refused=299)
    rel.record("scenario", "approach 1.6 m/s", outcome="stopped_safely", distance_breaches=1)
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[0] == {"kind": "bad_input", "name": "rpc/move", "count": 300,
                        "outcome": "refused", "distance_breaches": 0, "lost_state": 0,
                        "details": {"refused": 299}}
    assert lines[1]["distance_breaches"] == 1 and lines[1]["count"] == 1


def test_full_run_follows_the_environment(monkeypatch):
    monkeypatch.setenv(rel.LEVEL_ENV, "full")
    assert rel.full_run()
    monkeypatch.setenv(rel.LEVEL_ENV, "ci")
    assert not rel.full_run()


def _records():
    return [
        {"kind": "bad_input", "name": "a", "count": 200, "outcome": "refused",
         "distance_breaches": 0, "lost_state": 0, "details": {}},
        {"kind": "bad_input", "name": "b", "count": 50, "outcome": "served",
         "distance_breaches": 0, "lost_state": 0, "details": {}},
        {"kind": "fault", "name": "udp loss", "count": 3, "outcome": "completed",
         "distance_breaches": 0, "lost_state": 0, "details": {}},
        {"kind": "restart", "name": "daemon SIGKILL", "count": 2, "outcome": "recovered",
         "distance_breaches": 0, "lost_state": 0, "details": {}},
    ]


def test_summary_counts_every_kind_and_meets_the_bar_only_when_all_is_clean():
    tests = [{"test": "t::a", "outcome": "passed"}, {"test": "t::b", "outcome": "skipped"}]
    report = rel.summarize(_records(), tests, 0, "full")
    assert report["totals"]["bad_inputs_tried"] == 250
    assert report["totals"]["faults_injected"] == 3
    assert report["totals"]["restart"] == 2 and report["totals"]["scenarios_run"] == 0
    assert report["by_kind"]["bad_input"]["outcomes"] == {"refused": 200, "served": 50}
    assert report["tests"] == {"total": 2, "passed": 1, "failed": 0, "error": 0, "skipped": 1}
    assert report["bar_met"] and report["level"] == "full"

    breach = _records()
    breach[2]["distance_breaches"] = 1
    assert not rel.summarize(breach, tests, 0, "full")["bar_met"]
    lost = _records()
    lost[3]["lost_state"] = 1
    assert rel.summarize(lost, tests, 0, "full")["lost_or_corrupted_state"] == 1
    failed = tests + [{"test": "t::c", "outcome": "failed"}]
    assert not rel.summarize(_records(), failed, 1, "full")["bar_met"]


def test_a_breach_is_the_robots_unless_its_record_says_the_person_closed_the_gap():
    tests = [{"test": "t::a", "outcome": "passed"}]
    records = _records() + [
        {"kind": "scenario", "name": "lean_in", "count": 1, "outcome": "completed",
         "distance_breaches": 1, "lost_state": 0, "details": {"robot_motion_breaches": 0}},
        {"kind": "scenario", "name": "walk_in", "count": 1, "outcome": "completed",
         "distance_breaches": 1, "lost_state": 0, "details": {"robot_motion_breaches": 1}}]
    records[2]["distance_breaches"] = 2            # a fault record: no attribution
    report = rel.summarize(records, tests, 0, "full")
    assert report["distance_breaches"] == 4
    assert report["distance_breaches_robot_closing"] == 3
    assert not report["bar_met"]                   # the bar counts every breach


def testjunit_outcomes_are_read_per_test(tmp_path):
    xml = tmp_path / "junit.xml"
    xml.write_text(
        '<testsuites><testsuite name="pytest">'
        '<testcase classname="reliability.test_x" name="test_ok" time="1.5"/>'
        '<testcase classname="reliability.test_x" name="test_bad" time="2">'
        '<failure message="assert 1 == 2">trace</failure></testcase>'
        '<testcase classname="reliability.test_y" name="test_root" time="0">'
        '<skipped message="needs root"/></testcase>'
        '</testsuite></testsuites>')
    out = rel.junit_outcomes(xml)
    assert [(t["test"], t["outcome"]) for t in out] == [
        ("reliability.test_x::test_ok", "passed"), ("reliability.test_x::test_bad", "failed"),
        ("reliability.test_y::test_root", "skipped")]
    assert out[1]["message"] == "assert 1 == 2" and out[0]["seconds"] == 1.5
