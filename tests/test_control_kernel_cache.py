"""numba's on-disk cache: a second process building the ticks loads every kernel from the
cache and compiles none; without any writable cache location the kernels still compile,
into the fallback folder."""

import json
import os
import subprocess
import sys
import textwrap

_BUILD_TICKS = textwrap.dedent("""
    import json
    from handover.control import kernels
    from handover.control.pipeline import FanucTick, KinovaTick
    from handover.models import capsule_kernels, load_robot
    FanucTick(load_robot("fanuc_lrmate200id7l"))
    KinovaTick(load_robot("kinova_gen3_7dof"))
    hits = misses = 0
    for module in (kernels, capsule_kernels):
        for name in dir(module):
            stats = getattr(getattr(module, name), "stats", None)
            if stats is not None:
                hits += sum(stats.cache_hits.values())
                misses += sum(stats.cache_misses.values())
    print(json.dumps({"hits": hits, "misses": misses}))
""")


def _run(code: str, env: dict) -> dict:
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=240, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_every_kernel_from_the_cache():
    """The first process may compile (a fresh checkout) or load; the second only loads."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    _run(_BUILD_TICKS, env)
    second = _run(_BUILD_TICKS, env)
    assert second["misses"] == 0 and second["hits"] >= 15, second


def test_without_a_writable_cache_location_the_fallback_folder_is_used(tmp_path):
    """numba refuses cache=True when it finds no writable place (read-only install and
    home); models.jit then caches in a per-user temporary folder. Simulated by leaving
    numba only the locator that reads NUMBA_CACHE_DIR, with that variable unset."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["TMPDIR"] = str(tmp_path)
    (tmp_path / "twice.py").write_text("from handover.models.jit import kernel\n\n\n"
                                       "@kernel\ndef twice(x):\n    return 2.0 * x\n")
    env["PYTHONPATH"] = str(tmp_path)
    code = textwrap.dedent("""
        import json
        from numba.core import caching, config
        caching.CacheImpl._locator_classes = [caching.UserProvidedCacheLocator]
        from handover.models.jit import fallback_cache_dir
        from twice import twice
        print(json.dumps({"value": twice(1.5), "cache_dir": config.CACHE_DIR,
                          "fallback": fallback_cache_dir(),
                          "misses": sum(twice.stats.cache_misses.values())}))
    """)
    got = _run(code, env)
    assert got["value"] == 3.0
    assert got["cache_dir"] == got["fallback"] and got["fallback"].startswith(str(tmp_path))
    assert got["misses"] == 1 and any(os.scandir(got["cache_dir"]))
