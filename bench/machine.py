"""What machine a benchmark ran on, so that every figure can be quoted with it."""

from __future__ import annotations

import os
import platform
import sys

from handover.rt_loop.realtime import realtime_kernel


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """CPU, core count, kernel and Python: the context a timing figure needs."""
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "kernel": platform.release(),
        "realtime_kernel": realtime_kernel(),
        "python": sys.version.split()[0],
        "machine": platform.machine(),
    }
