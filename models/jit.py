"""How the per-tick kernels are compiled: numba, ahead of the real-time loop, cached on disk.

Why numba: the control tick is dozens of numpy calls on arrays of 3 to 100 numbers, and
each call costs about a microsecond of interpreter overhead, so the tick was overhead,
not arithmetic (cProfile; ``handover bench control``). No library does the fused work
for our data layout (capsule-pair closest points over all robot x human pairs, the pair
kinematics from Pinocchio's Jacobians, the viable jerk bounds, the safety-index rows),
so those loops are written once in plain Python and compiled by numba.

- ``kernel(func)``: ``numba.njit`` with the flags every kernel uses: ``cache=True`` (the
  machine code is stored beside the source, or in the user's cache; a second process
  loads it in milliseconds instead of compiling for seconds), ``nogil=True`` (a kernel
  never holds the GIL against the daemon's other threads) and no fastmath (IEEE results
  in source order, the same numbers as the plain-Python version of the same function).
- No writable cache location (a read-only install and a read-only home, e.g. a locked-
  down service): numba refuses ``cache=True``; the cache then goes to a per-user folder
  in the temporary directory (``NUMBA_CACHE_DIR`` set by the deployment wins over all).
- Kernels compile on their first call: each user (``FanucTick``, ``KinovaTick``, ...)
  calls its kernels once on its own buffers at construction (``warm_up``), so neither
  compiling nor loading the cache ever happens inside the real-time loop.

Only the kernel modules import this one (and numba, ~0.3 s): a process that never builds
a controller never loads numba.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable

import numba
from numba.core import config

__all__ = ["kernel", "fallback_cache_dir"]

_FLAGS = {"cache": True, "nogil": True, "fastmath": False}


def fallback_cache_dir() -> str:
    """The cache folder used when neither the package folder nor the home is writable."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return os.path.join(tempfile.gettempdir(), f"handover-numba-cache-{uid}")


def kernel(func: Callable) -> Callable:
    """``func`` compiled by numba (lazily, on first call) with the project's flags."""
    try:
        return numba.njit(**_FLAGS)(func)
    except RuntimeError:
        # numba found no writable cache location ("no locator available"): use ours
        if config.CACHE_DIR:
            raise
        config.CACHE_DIR = fallback_cache_dir()
        os.makedirs(config.CACHE_DIR, mode=0o700, exist_ok=True)
        return numba.njit(**_FLAGS)(func)
