"""systemd integration: the notify protocol, the unit file, READY/WATCHDOG from a real daemon."""

from __future__ import annotations

import configparser
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from daemon_support import DaemonProcess, stand_in_profile
from fanuc_support import EmulatorProcess
from handover.daemon.sd_notify import Notifier

UNIT = Path(__file__).resolve().parents[1] / "deploy" / "systemd" / "handover-daemon@.service"


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(5.0)
    yield sock, str(path)
    sock.close()


def test_notifier_sends_ready_watchdog_and_stopping_datagrams(notify_socket):
    sock, path = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_interval_s == 1.0
    n.ready("robot up")
    n.watchdog()
    n.stopping("to rest")
    assert sock.recv(256) == b"READY=1\nSTATUS=robot up"
    assert sock.recv(256) == b"WATCHDOG=1"
    assert sock.recv(256) == b"STOPPING=1\nSTATUS=to rest"
    n.close()


def test_notifier_speaks_to_abstract_sockets():
    name = f"handover-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        Notifier({"NOTIFY_SOCKET": "@" + name}).ready("up")
        assert sock.recv(64).startswith(b"READY=1")
    finally:
        sock.close()


def test_without_systemd_or_for_another_pid_nothing_is_sent():
    assert not Notifier({}).enabled
    Notifier({}).ready("nobody listens")  # must not raise
    other = Notifier({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000000",
                      "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval_s is None


def test_unit_file_runs_the_daemon_as_a_notify_service_without_root():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(UNIT)
    service = unit["Service"]
    assert service["Type"] == "notify"
    assert service["NotifyAccess"] == "main"
    assert service["WatchdogSec"] == "2s"
    assert service["Restart"] == "on-failure"
    assert service["KillMode"] == "mixed"
    assert service["LimitRTPRIO"] == "90"
    assert service["LimitMEMLOCK"] == "infinity"
    assert set(service["AmbientCapabilities"].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert service["User"] != "root"
    assert "CPUSchedulingPolicy" not in service  # would make Zenoh's threads FIFO too
    assert "handover daemon --profile" in service["ExecStart"]


def _datagrams(sock, seconds: float) -> list[bytes]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        sock.settimeout(max(0.01, end - time.monotonic()))
        try:
            out.append(sock.recv(512))
        except TimeoutError:
            break
    return out


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_ready_after_the_robot_is_up_watchdog_only_while_the_rt_loop_lives(
        tmp_path, notify_socket, monkeypatch):
    sock, path = notify_socket
    emulator = EmulatorProcess(tmp_path)
    profile, endpoint = stand_in_profile(tmp_path, "fanuc_lrmate200id7l", *emulator.address)
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # ping every 0.2 s
    daemon = DaemonProcess(profile, endpoint, "fanuc", tmp_path / "daemon.log")
    client = None
    try:
        sock.settimeout(25)
        first = sock.recv(512)
        assert first.startswith(b"READY=1\nSTATUS=robot fanuc up"), first
        client = daemon.client()
        daemon.wait_ready(client)
        assert client.status().state.lifecycle.value == "active"
        pings = _datagrams(sock, 1.0)
        assert pings.count(b"WATCHDOG=1") >= 3
        rt_pid = client.status().rt_pid
        os.kill(rt_pid, signal.SIGKILL)  # the rt loop dies: no more pings, daemon fails
        assert daemon.proc.wait(timeout=10) == 1
        after = _datagrams(sock, 0.3)
        assert b"WATCHDOG=1" not in after[1:]  # at most one ping already in flight
        assert "rt process" in daemon.log() and "ended" in daemon.log()
    finally:
        if client is not None:
            client.close()
        daemon.close()
        emulator.kill()
