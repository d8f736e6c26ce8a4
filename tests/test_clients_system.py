"""The process bring-up shared by the demo and the soak: a Ctrl-C that lands while a child
is being started must not leave that child unknown to the shutdown."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from handover.clients import system as system_module
from handover.clients.system import System

def _wait_exec(pid: int) -> None:
    """Until the child runs the handover command (past fork, preexec and exec)."""
    deadline = time.monotonic() + 10.0
    while b"handover" not in Path(f"/proc/{pid}/cmdline").read_bytes():
        assert time.monotonic() < deadline, "the child never exec'd"
        time.sleep(0.01)


@pytest.mark.integration
def test_a_ctrl_c_right_after_the_fork_still_leaves_the_child_listed(tmp_path, monkeypatch):
    system = System("fanuc", tmp_path)
    real_popen = subprocess.Popen

    def popen_then_ctrl_c(*args, **kwargs):
        proc = real_popen(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)   # the user's Ctrl-C, the child just forked
        return proc

    monkeypatch.setattr(system_module.subprocess, "Popen", popen_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        system.start("emulator", ["sim-robot", "fanuc", "--address", "127.0.0.1:0"])
    monkeypatch.undo()
    (child,) = system.children                 # listed, so the shutdown stops it
    assert child.alive()
    _wait_exec(child.proc.pid)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    codes = system.stop_all()
    assert set(codes) == {"emulator"} and not child.alive()


@pytest.mark.integration
def test_the_ctrl_c_is_deferred_whichever_thread_the_kernel_gives_it_to(tmp_path, monkeypatch):
    """With other threads running (as Zenoh's are), a process-directed SIGINT may land on
    any of them; the Python handler still runs in the main thread, and is deferred."""
    stop = threading.Event()
    workers = [threading.Thread(target=stop.wait, daemon=True) for _ in range(8)]
    for worker in workers:
        worker.start()
    system = System("fanuc", tmp_path)
    real_popen = subprocess.Popen

    def popen_then_ctrl_c(*args, **kwargs):
        proc = real_popen(*args, **kwargs)
        for _ in range(5):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        return proc

    monkeypatch.setattr(system_module.subprocess, "Popen", popen_then_ctrl_c)
    try:
        with pytest.raises(KeyboardInterrupt):
            system.start("emulator", ["sim-robot", "fanuc", "--address", "127.0.0.1:0"])
        monkeypatch.undo()
        assert len(system.children) == 1
    finally:
        stop.set()
        system.stop_all()
