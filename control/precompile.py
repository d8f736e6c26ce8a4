"""Every control kernel compiled into numba's on-disk cache, ahead of the processes.

Why ahead: a process that finds no cached machine code compiles each kernel on first use,
about 11 s for the lot on a quiet 2-core machine and several times that under load. The
daemon's rt process does it while the robot waits to be brought up (its ready timeout
runs), and the demo's processes each do it at once after a fresh install. Compiled once
here (``handover model compile``, ``make install``), every process after loads the cache
in about half a second.

Building both robots' control ticks touches every kernel: their constructors run each
kernel on their own buffers (``warm_up``), which is what compiles or loads it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

__all__ = ["KernelCache", "compile_kernels"]


@dataclass(frozen=True)
class KernelCache:
    """What ``compile_kernels`` did: kernels compiled now, loaded from the cache, seconds."""

    compiled: int
    loaded: int
    seconds: float
    cache_dir: str

    def summary(self) -> str:
        return (f"{self.compiled} kernel signatures compiled, {self.loaded} loaded from the "
                f"cache, in {self.seconds:.1f} s (cache: {self.cache_dir})")


def compile_kernels() -> KernelCache:
    """Build the FANUC and Gen3 control ticks once, so that every kernel is in the cache."""
    started = time.perf_counter()
    from handover.control import kernels
    from handover.control.pipeline import FanucTick, KinovaTick
    from handover.models import capsule_kernels, load_robot

    FanucTick(load_robot("fanuc_lrmate200id7l"))
    KinovaTick(load_robot("kinova_gen3_7dof"))
    compiled = loaded = 0
    for module in (kernels, capsule_kernels):
        for name in dir(module):
            stats = getattr(getattr(module, name), "stats", None)
            if stats is not None:
                compiled += sum(stats.cache_misses.values())
                loaded += sum(stats.cache_hits.values())
    return KernelCache(compiled, loaded, time.perf_counter() - started, _cache_dir())


def _cache_dir() -> str:
    """Where numba keeps the cache: NUMBA_CACHE_DIR (or models.jit's fallback) if set."""
    from numba.core import config
    return str(config.CACHE_DIR) if config.CACHE_DIR else "beside the sources, or the user's cache"
