"""The soak's repeated scenario and its cycle verdicts, without the system running."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from handover.bench._soak_cycles import CycleLog, PersonLog
from handover.bench._soak_scenario import HandoverTimeline, repeated_handovers
from handover.clients.system import default_scenario
from handover.task.scenario import load_scenario, parse_scenario


def _tags(scenario) -> list[str]:
    return [a.__struct_config__.tag for a in scenario.timeline]


def test_the_repeated_scenario_is_the_shipped_one_with_its_block_n_times():
    source = default_scenario("fanuc")
    shipped = load_scenario(source)
    parts = HandoverTimeline(shipped)
    repeated = parse_scenario(repeated_handovers(source, 3))
    assert _tags(repeated) == ([_tags(shipped)[0], "stand"]
                               + ["request", "stand", "reach", "take", "stand", "hand_back",
                                  "stand"] * 3 + ["leave"])
    assert repeated.timeline[:len(parts.approach)] == tuple(parts.approach)
    assert repeated.timeline[-len(parts.block) - 1:-1] == tuple(parts.block)
    assert (repeated.person, repeated.objects, repeated.seed) == \
        (shipped.person, shipped.objects, shipped.seed)
    assert parts.block_s() == pytest.approx(sum(a.duration_s for a in parts.block))


def test_the_person_rests_at_least_rest_s_between_handovers():
    source = default_scenario("fanuc")
    shipped = HandoverTimeline(load_scenario(source))
    assert shipped.block[-1].duration_s == 12.0
    repeated = parse_scenario(repeated_handovers(source, 2, rest_s=20.0))
    stands = [a.duration_s for a in repeated.timeline
              if a.__struct_config__.tag == "stand"]
    assert stands == [1.0, 2.5, 3.0, 20.0, 2.5, 3.0, 20.0]
    longer = HandoverTimeline(load_scenario(source), rest_s=5.0)   # never shortened
    assert longer.block == shipped.block
    assert HandoverTimeline(load_scenario(source), 20.0).block_s() == shipped.block_s() + 8.0


def test_a_scenario_without_a_handover_block_is_refused(tmp_path):
    path = tmp_path / "stand.toml"
    path.write_text('robot = "fanuc_lrmate200id7l"\n[[timeline]]\naction = "stand"\n')
    with pytest.raises(ValueError, match="no request"):
        repeated_handovers(path, 2)
    with pytest.raises(ValueError, match="count"):
        repeated_handovers(default_scenario("fanuc"), 0)


def _change(t, previous, phase, reason="", cycle=0):
    return SimpleNamespace(t=t, previous=previous, phase=phase, reason=reason, cycle=cycle)


def _play(log: CycleLog, *changes) -> None:
    for change in changes:
        log.take(change)


def test_cycles_end_in_idle_after_home_and_count_only_when_the_planner_counted():
    log = CycleLog(t0=0.0)
    _play(log, _change(10.0, "idle", "reach_object"), _change(20.0, "place", "home"),
          _change(31.5, "home", "idle", "home: handover complete", cycle=1))
    assert log.running_since() is None
    _play(log, _change(40.0, "idle", "reach_object"), _change(50.0, "wait_take", "return_tool"),
          _change(62.0, "home", "idle", "home: nobody took the tool", cycle=1))
    ended = log.ended()
    assert [c.outcome for c in ended] == ["completed", "failed: home: nobody took the tool"]
    assert [c.duration_s for c in ended] == [21.5, 22.0]
    assert not log.aborted


def test_an_abort_ends_the_cycle_and_marks_the_log():
    log = CycleLog(t0=0.0)
    _play(log, _change(1.0, "idle", "reach_object"), _change(2.0, "reach_object", "aborted",
                                                            "abort requested"))
    assert log.aborted and log.ended()[0].outcome == "aborted: abort requested"


def test_a_cycle_that_overruns_is_ended_by_the_soak():
    log = CycleLog(t0=0.0)
    _play(log, _change(1.0, "idle", "reach_object"), _change(2.0, "reach_object", "grasp"))
    assert log.running_since() is not None
    log.end_running("failed: not ended within 120 s (phase grasp)")
    assert log.running_since() is None and not log.ended()[0].completed


def test_the_persons_gave_up_fails_the_cycle_that_just_ended(tmp_path):
    path = tmp_path / "perception.log"
    person = PersonLog(path)
    assert person.gave_up() == []                      # no log yet
    lines = [{"person": "take", "t": 9.0, "outcome": "holding 'drill'"},
             {"person": "hand_back", "t": 20.0, "outcome": "gave up: the robot did not "
                                                            "take 'drill' in 30.0 s"}]
    path.write_text("".join(json.dumps(x) + "\n" for x in lines) + "other output\n"
                    + '{"person": "take"')          # a line still being written
    verdicts = person.gave_up()
    assert verdicts == ["failed: the person's hand_back gave up: the robot did not take "
                        "'drill' in 30.0 s"]
    assert person.gave_up() == []                      # read once
    log = CycleLog(t0=0.0)
    _play(log, _change(1.0, "idle", "reach_object"))
    log.person_gave_up(verdicts[0])                    # while the cycle runs
    _play(log, _change(30.0, "home", "idle", "home: handover complete", cycle=1))
    assert log.ended()[0].outcome == verdicts[0] and log.ended()[0].duration_s == 29.0


def test_a_person_giving_up_between_cycles_is_a_failure_of_its_own():
    log = CycleLog(t0=0.0)
    _play(log, _change(1.0, "idle", "reach_object"),
          _change(30.0, "home", "idle", "home: handover complete", cycle=1))
    log.person_gave_up("failed: the person's take gave up: no tool")
    _play(log, _change(60.0, "idle", "reach_object"),
          _change(80.0, "home", "idle", "home: handover complete", cycle=2))
    outcomes = [(c.outcome, c.duration_s) for c in log.ended()]
    assert outcomes == [("completed", 29.0),
                        ("failed: the person's take gave up: no tool (no cycle ran)", None),
                        ("completed", 20.0)]
