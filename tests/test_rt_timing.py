"""Clock, timing statistics and real-time set-up (at normal priority: IGNORE policy)."""

from __future__ import annotations

import gc
import os

import numpy as np
import pytest

from handover.bench.stats import summarize_us
from handover.errors import ConfigError, RealtimeError
from handover.rt_loop import realtime
from handover.rt_loop.clock import FakeClock, MonotonicClock
from handover.rt_loop.config import RtConfig
from handover.rt_loop.stats import LogHistogram, LoopStats


def test_monotonic_clock_never_wakes_before_an_absolute_deadline():
    clock = MonotonicClock()
    deadline = clock.now() + 0.002
    for _ in range(20):
        woke = clock.sleep_until(deadline)
        assert woke >= deadline
        deadline += 0.001


def test_a_deadline_in_the_past_returns_at_once_without_sleeping():
    clock = MonotonicClock()
    past = clock.now() - 1.0
    assert clock.sleep_until(past) >= past


def test_final_spin_also_never_wakes_early():
    clock = MonotonicClock(spin_s=200e-6)
    deadline = clock.now() + 0.001
    assert clock.sleep_until(deadline) >= deadline
    with pytest.raises(ValueError, match="spin_s"):
        MonotonicClock(spin_s=-1.0)


def test_fake_clock_jumps_to_deadlines_plus_latency_and_cannot_go_back():
    clock = FakeClock(start=5.0, wake_latency=lambda d: 1e-4 if d > 6 else 0.0)
    assert clock.sleep_until(6.0) == 6.0
    assert clock.sleep_until(7.0) == pytest.approx(7.0001)
    clock.advance(0.5)
    assert clock.sleep_until(7.2) == pytest.approx(7.5001)  # already late: no sleep
    with pytest.raises(ValueError):
        clock.advance(-1.0)


def test_histogram_quantiles_match_exact_percentiles_within_bin_width():
    rng = np.random.default_rng(1)
    x = rng.lognormal(mean=np.log(80e-6), sigma=0.8, size=20_000)
    h = LogHistogram()
    for v in x:
        h.record(float(v))
    exact = summarize_us(x)
    assert h.quantile(0.5) * 1e6 == pytest.approx(exact["median_us"], rel=0.006)
    assert h.quantile(0.99) * 1e6 == pytest.approx(exact["p99_us"], rel=0.006)
    assert h.quantile(0.999) * 1e6 == pytest.approx(exact["p999_us"], rel=0.02)
    assert h.max == x.max() and h.quantile(1.0) == x.max()


def test_histogram_handles_zero_and_out_of_range_samples():
    h = LogHistogram()
    h.record(0.0)
    h.record(100.0)      # beyond 10 s: last bin, exact max kept
    assert h.n == 2 and h.max == 100.0
    assert h.quantile(0.5) == h.lo
    h.reset()
    assert h.n == 0 and h.quantile(0.5) == 0.0


def test_loop_stats_count_ticks_overruns_and_replies():
    s = LoopStats(0.001)
    for i in range(1, 7):
        s.record(i * 1e-6, i * 2e-6)
    s.record_reply(300e-6)
    s.record_overrun(3)
    f = s.figures()
    assert f.ticks == 6 and f.overruns == 1 and f.missed_deadlines == 3
    assert f.compute_max_us == pytest.approx(12.0) and f.wake_max_us == pytest.approx(6.0)
    assert f.replies == 1 and f.reply_p50_us == pytest.approx(300.0)
    assert len(f.timing()) == 12
    s.reset()
    assert s.figures().ticks == 0 and s.overruns == 0


def test_rt_config_names_the_bad_field_and_range():
    with pytest.raises(ConfigError, match="rt.priority.*0..99"):
        RtConfig(priority=120).validate()
    with pytest.raises(ConfigError, match="rt.spin_us"):
        RtConfig(period=0.001, spin_us=1000.0).validate()
    with pytest.raises(ConfigError, match="rt.human_max_age_s"):
        RtConfig(human_max_age_s=0.0).validate()
    with pytest.raises(ConfigError, match="rt.policy.*enforce"):
        RtConfig(policy="sometimes").validate()
    assert RtConfig().validate().human_max_age_s == 0.2


def _unprivileged(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "_lock_memory",
                        lambda wanted, problems: problems.append("mlockall refused: "
                                                                 "Cannot allocate memory")
                        or False)


def test_enforce_refuses_without_fifo_and_locked_memory(monkeypatch):
    _unprivileged(monkeypatch)
    with pytest.raises(RealtimeError, match="--allow-non-rt") as info:
        realtime.setup_realtime(RtConfig(priority=80), allow_non_rt=False, gc_off=False)
    report = info.value.report
    assert not report.sched_fifo and not report.memory_locked
    assert any("SCHED_FIFO 80 refused" in p for p in report.problems)
    assert any("mlockall refused" in p for p in report.problems)


def test_allow_non_rt_runs_anyway_and_reports_what_it_got(monkeypatch):
    _unprivileged(monkeypatch)
    report = realtime.setup_realtime(RtConfig(priority=80), allow_non_rt=True, gc_off=False)
    assert report.policy == "ignore" and not report.realtime
    assert report.cpu_affinity == tuple(sorted(os.sched_getaffinity(0)))
    assert "SCHED_OTHER" in report.summary() and "memory not locked" in report.summary()


def test_normal_priority_setup_sets_timer_slack_and_freezes_the_gc():
    cfg = RtConfig(priority=0, lock_memory=False, timer_slack_ns=1000, policy="ignore")
    before = os.sched_getaffinity(0)
    try:
        report = realtime.setup_realtime(cfg, allow_non_rt=True, gc_off=True)
        assert report.timer_slack_ns == 1000
        assert not gc.isenabled() and report.gc_frozen
        assert not report.sched_fifo
        assert "SCHED_FIFO not requested" in " ".join(report.problems)
    finally:
        realtime.release_gc()
        realtime._set_timer_slack(50_000, [])
        os.sched_setaffinity(0, before)
    assert gc.isenabled()
