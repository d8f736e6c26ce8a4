"""Per-loop timing statistics, preallocated: wake latency and compute time histograms.

Each tick records two durations: the *wake latency* (how late the loop woke after its
deadline) and the *compute time* (wake-up to end of the tick's work). Samples go into
log-spaced histograms allocated once (0.5 % relative bin width from 0.1 us to 10 s), so
recording costs two logarithms and two increments, never an allocation that grows, and
percentiles stay available for runs of any length. The exact maximum is kept aside.

A third histogram, ``reply``, holds the robot's status-to-command latency (from the
arrival of a robot packet to the answer leaving), one sample per answered packet.

Counters: ``overruns`` (ticks whose work ended after the next deadline) and
``missed_deadlines`` (periods skipped because of them: the loop does not try to catch
up with a burst of late ticks, it counts them and goes on with the next future deadline,
as ros2_control does).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

__all__ = ["LoopStats", "LoopFigures", "LogHistogram"]


class LogHistogram:
    """Counts of durations in log-spaced bins; quantiles answered from the bin edges."""

    def __init__(self, lo_s: float = 1e-7, hi_s: float = 10.0, rel_width: float = 0.005):
        self.lo = lo_s
        self._inv_log_step = 1.0 / math.log1p(rel_width)
        self.n_bins = int(math.ceil(math.log(hi_s / lo_s) * self._inv_log_step)) + 2
        self.counts = np.zeros(self.n_bins, dtype=np.int64)
        # Upper edge of each bin; bin 0 holds everything below lo.
        self.edges = lo_s * np.exp(np.arange(self.n_bins) / self._inv_log_step)
        self.n = 0
        self.max = 0.0

    def record(self, x: float) -> None:
        if x <= self.lo:
            i = 0
        else:
            i = int(math.log(x / self.lo) * self._inv_log_step) + 1
            if i >= self.n_bins:
                i = self.n_bins - 1
        self.counts[i] += 1
        self.n += 1
        if x > self.max:
            self.max = x

    def quantile(self, q: float) -> float:
        """The smallest bin upper edge below which a fraction ``q`` of samples lie
        (within 0.5 % above the true value; never more than the true maximum)."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.n))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        return min(float(self.edges[i]), self.max)

    def reset(self) -> None:
        self.counts[:] = 0
        self.n = 0
        self.max = 0.0


class LoopFigures(msgspec.Struct, frozen=True, kw_only=True):
    """A snapshot of the loop statistics (microseconds)."""

    ticks: int
    overruns: int
    missed_deadlines: int
    wake_p50_us: float
    wake_p99_us: float
    wake_p999_us: float
    wake_max_us: float
    compute_p50_us: float
    compute_p99_us: float
    compute_p999_us: float
    compute_max_us: float
    reply_p50_us: float
    reply_p99_us: float
    reply_p999_us: float
    reply_max_us: float
    replies: int

    def timing(self) -> tuple[float, ...]:
        """The twelve percentiles in the order of ``bridge.STATE_TIMING``."""
        return (self.wake_p50_us, self.wake_p99_us, self.wake_p999_us, self.wake_max_us,
                self.compute_p50_us, self.compute_p99_us, self.compute_p999_us,
                self.compute_max_us, self.reply_p50_us, self.reply_p99_us,
                self.reply_p999_us, self.reply_max_us)


class LoopStats:
    """Timing of one loop: call ``record(wake_latency_s, compute_s)`` once per tick."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.wake = LogHistogram()
        self.compute = LogHistogram()
        self.reply = LogHistogram()
        self.overruns = 0
        self.missed_deadlines = 0

    @property
    def ticks(self) -> int:
        return self.wake.n

    def record(self, wake_latency_s: float, compute_s: float) -> None:
        self.wake.record(wake_latency_s)
        self.compute.record(compute_s)

    def record_reply(self, latency_s: float) -> None:
        self.reply.record(latency_s)

    def record_overrun(self, missed_periods: int) -> None:
        self.overruns += 1
        self.missed_deadlines += missed_periods

    def figures(self) -> LoopFigures:
        """Percentiles so far (allocates: call outside the tick or at a low rate)."""
        w, c, r = self.wake, self.compute, self.reply
        return LoopFigures(
            ticks=self.ticks, overruns=self.overruns, missed_deadlines=self.missed_deadlines,
            wake_p50_us=w.quantile(0.5) * 1e6, wake_p99_us=w.quantile(0.99) * 1e6,
            wake_p999_us=w.quantile(0.999) * 1e6, wake_max_us=w.max * 1e6,
            compute_p50_us=c.quantile(0.5) * 1e6, compute_p99_us=c.quantile(0.99) * 1e6,
            compute_p999_us=c.quantile(0.999) * 1e6, compute_max_us=c.max * 1e6,
            reply_p50_us=r.quantile(0.5) * 1e6, reply_p99_us=r.quantile(0.99) * 1e6,
            reply_p999_us=r.quantile(0.999) * 1e6, reply_max_us=r.max * 1e6, replies=r.n)

    def reset(self) -> None:
        self.wake.reset()
        self.compute.reset()
        self.reply.reset()
        self.overruns = 0
        self.missed_deadlines = 0
