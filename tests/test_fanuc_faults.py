"""Real client against the emulator process: clean ends (also on SIGTERM), foreign traffic,
and injected loss and duplicates handled without an alarm."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fanuc_support import RuckigStreamer, bring_up, emulator, stream  # noqa: F401 (fixture)
from handover.adapters.fanuc import codec
from handover.adapters.fanuc.client import StreamMotionClient
from handover.rt_loop.pipeline import Result

pytestmark = pytest.mark.integration

HOME = np.deg2rad([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])
TARGETS = [HOME + np.array([0.4, 0.2, 0.3, 0.5, 0.3, 0.8]), HOME]
TESTS = Path(__file__).resolve().parent


def test_clean_last_data_shutdown(emulator):
    emu = emulator()
    client = StreamMotionClient(emu.config())
    client.configure()
    client.activate()
    stream(client, RuckigStreamer(client, TARGETS), 1.0)         # moves, then comes to rest
    client.deactivate()
    assert client.latest is not None and not client.latest.ready
    client.cleanup()
    report = emu.finish()
    kinds = [e["kind"] for e in report["events"]]
    assert kinds[-2:] == ["last_data", "stop"]
    assert report["counters"]["clean_stops"] == 1 and report["alarms"] == []


def test_sigterm_ends_the_session_cleanly(emulator):
    emu = emulator()
    code = (f"import sys; sys.path.insert(0, {str(TESTS)!r}); import fanuc_support; "
            f"sys.exit(fanuc_support.hold_until_sigterm({emu.address[0]!r}, {emu.address[1]}))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "active"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert proc.stdout.readline().strip() == "stopped"
    finally:
        if proc.poll() is None:
            proc.kill()
    report = emu.finish()
    assert report["counters"]["clean_stops"] == 1 and report["counters"]["unclean_stops"] == 0
    assert report["alarms"] == []


def test_foreign_status_packets_are_ignored(emulator):
    emu = emulator()
    client = StreamMotionClient(emu.config())
    client.configure()
    client.activate()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake = codec.encode_status(codec.Status(
        seq=100000, status=0x0F, time_stamp_ms=0, cartesian=codec.ZERO9,
        joints=(50.0,) * 9, current=codec.ZERO9))
    client_addr = ("127.0.0.1", client.sock.getsockname()[1])
    seen = []
    for i in range(60):
        if i % 3 == 0:
            stranger.sendto(fake, client_addr)
        client.wait(0.1)
        status = client.poll()
        if status is not None:
            seen.append(status.seq)
            assert client.hold()
    stranger.close()
    client.cleanup()
    report = emu.finish()
    assert client.counters.foreign_packets == 20
    assert max(seen) < 100000
    assert report["alarms"] == [] and report["counters"]["unanswered_statuses"] == 0


def test_five_percent_loss_and_duplicates_without_alarm(emulator):
    emu = emulator("--drop", "0.05", "--duplicate", "0.05", "--seed", "11",
                   "--buffer-cycles", "6")
    client = StreamMotionClient(emu.config())
    client.configure()
    client.activate()
    stream(client, RuckigStreamer(client, TARGETS), 5.0)
    client.cleanup()
    report = emu.finish()
    assert report["alarms"] == []
    assert report["faults_out"]["dropped"] > 0 and report["faults_in"]["dropped"] > 0
    assert report["faults_out"]["duplicated"] > 0 and report["counters"]["duplicates"] > 0
    assert client.counters.status_gaps > 0 and client.counters.stale_statuses > 0
    assert client.counters.catch_up_commands > 0 and client.counters.rejected_commands == 0
    assert report["counters"]["missed"] > 0 and report["counters"]["underflows"] == 0


def test_sigusr1_estops_the_emulator_and_the_client_sees_the_fault(emulator):
    emu = emulator()
    client = bring_up(emu)
    assert client.hold()
    emu.proc.send_signal(signal.SIGUSR1)
    outcome = None
    for _ in range(100):
        client.wait(0.1)
        outcome = client.read(0.0, 0.008)
        if outcome is Result.ERROR:
            break
        client.write(0.0, 0.008)
    assert outcome is Result.ERROR and "SYSRDY" in client.fault_text
    client.cleanup()
    report = emu.finish()
    assert [a["code"] for a in report["alarms"]] == ["SRVO-001"]
