"""Percentiles of timing samples, in one shape for every benchmark."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def summarize_us(samples_s: Sequence[float] | np.ndarray, period_s: float | None = None) -> dict:
    """Median, p99, p99.9 and max of durations given in seconds, reported in microseconds.

    With ``period_s`` the median and p99 are also given as a fraction of that period,
    which is how the control budget is stated (for example "p99 under 10 % of 1 ms").
    """
    x = np.asarray(samples_s, dtype=float) * 1e6
    if x.size == 0:
        raise ValueError("no samples to summarize")
    out = {
        "n": int(x.size),
        "median_us": float(np.median(x)),
        "p99_us": float(np.percentile(x, 99)),
        "p999_us": float(np.percentile(x, 99.9)),
        "max_us": float(x.max()),
        "mean_us": float(x.mean()),
    }
    if period_s:
        out["period_us"] = period_s * 1e6
        out["median_fraction_of_period"] = out["median_us"] / (period_s * 1e6)
        out["p99_fraction_of_period"] = out["p99_us"] / (period_s * 1e6)
    return out
