"""numba's on-disk cache: after ``handover model compile`` (what ``make install`` runs), a
second process loads every kernel from the cache and compiles none; without any writable cache location the kernels still compile,
into the fallback folder."""

import json
import os
import subprocess
import sys
import textwrap


def _compile(env: dict) -> dict:
    """``handover model compile --json`` in a process of its own."""
    done = subprocess.run([sys.executable, "-m", "handover", "model", "compile", "--json"],
                          env=env, capture_output=True, text=True, timeout=240, check=True)
    return json.loads(done.stdout)


def test_a_second_process_loads_every_kernel_from_the_cache():
    """The first process may compile (a fresh checkout) or load; the second only loads."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    _compile(env)
    second = _compile(env)
    assert second["compiled"] == 0 and second["loaded"] >= 15, second


def _run(code: str, env: dict) -> dict:
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=240, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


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
