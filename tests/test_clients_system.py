"""The process bring-up shared by the demo and the soak: a Ctrl-C that lands while a child
is being started must not leave that child unknown to the shutdown."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from handover.clients import system as system_module
from handover.clients.system import System

_HELD = (signal.SIGINT, signal.SIGTERM)


def _blocked_signals(pid: int) -> set[int]:
    mask = int(re.search(r"SigBlk:\s*([0-9a-f]+)",
                         Path(f"/proc/{pid}/status").read_text()).group(1), 16)
    return {sig for sig in range(1, 65) if mask >> (sig - 1) & 1}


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
    # the signals held in the parent are not held in the child: its Ctrl-C still works
    assert not _blocked_signals(child.proc.pid) & set(_HELD)
    assert not _blocked_signals(os.getpid()) & set(_HELD)   # and the parent's mask is back
    codes = system.stop_all()
    assert set(codes) == {"emulator"} and not child.alive()
