"""Helpers shared by the rt-loop integration tests: the FANUC emulator as a process."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from handover.daemon.profile import load_profile


def wait_for(predicate, timeout_s: float, step_s: float = 0.02):
    """Poll ``predicate`` until it is truthy or ``timeout_s`` passed; its last value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step_s)
    return predicate()


class Emulator:
    """``handover sim-robot fanuc`` on a free loopback port; ``finish()`` -> its report."""

    def __init__(self, workdir: Path) -> None:
        ready, self._report = workdir / "ready", workdir / "report.json"
        self.proc = subprocess.Popen([sys.executable, "-m", "handover", "sim-robot", "fanuc",
                                      "--address", "127.0.0.1:0", "--ready-file", str(ready),
                                      "--report", str(self._report)])
        assert wait_for(lambda: ready.exists() and ready.read_text().strip(), 30), \
            "the emulator did not start"
        host, port = ready.read_text().strip().rsplit(":", 1)
        self.host, self.port = host, int(port)

    def profile(self, **rt):
        """The shipped FANUC profile aimed at this emulator, with ``[rt]`` overrides."""
        profile = load_profile("fanuc_lrmate200id7l")
        return msgspec.structs.replace(
            profile, rt=msgspec.structs.replace(profile.rt, **rt),
            fanuc=msgspec.structs.replace(profile.fanuc, address=self.host, port=self.port))

    def finish(self) -> dict:
        self.proc.terminate()
        self.proc.wait(timeout=20)
        return json.loads(self._report.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def emulator(tmp_path):
    """A running FANUC emulator (killed after the test if still up)."""
    emu = Emulator(tmp_path)
    yield emu
    emu.kill()
