"""systemd integration: the notify protocol, the unit file, READY/WATCHDOG from a real daemon."""

from __future__ import annotations

import configparser
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daemon_support import DaemonProcess, stand_in_profile
from fanuc_support import EmulatorProcess
from handover.clients.cli.main import build_parser
from handover.daemon.sd_notify import Notifier

UNITS = Path(__file__).resolve().parents[1] / "deploy" / "systemd"
UNIT = UNITS / "handover-daemon@.service"
TASK_UNITS = ("handover-planner@.service", "handover-perception@.service")
_HARDENING = ("User", "Group", "NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp",
              "ProtectKernelTunables", "ProtectKernelModules", "ProtectControlGroups",
              "LockPersonality")
_RT_RIGHTS = ("LimitRTPRIO", "LimitMEMLOCK", "AmbientCapabilities", "CPUSchedulingPolicy",
              "CPUSchedulingPriority", "Nice")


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


def _unit(path: Path) -> configparser.ConfigParser:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(path)
    return unit


def test_unit_file_runs_the_daemon_as_a_notify_service_without_root():
    service = _unit(UNIT)["Service"]
    assert service["Type"] == "notify"
    assert service["NotifyAccess"] == "main"
    assert service["WatchdogSec"] == "2s"
    assert service["Restart"] == "on-failure"
    assert service["KillMode"] == "mixed"
    assert service["LimitRTPRIO"] == "90"
    assert service["LimitMEMLOCK"] == "infinity"
    # the compiled kernels' cache survives restarts under ProtectSystem=strict
    assert service["CacheDirectory"] == "handover"
    assert "Environment=NUMBA_CACHE_DIR=/var/cache/handover/numba" in UNIT.read_text()
    assert set(service["AmbientCapabilities"].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert service["User"] != "root"
    assert "CPUSchedulingPolicy" not in service  # would make Zenoh's threads FIFO too
    assert "handover daemon --profile" in service["ExecStart"]


@pytest.mark.parametrize("name", TASK_UNITS)
def test_planner_and_perception_units_have_the_daemons_hardening_and_no_rt_rights(name):
    daemon = _unit(UNIT)["Service"]
    unit = _unit(UNITS / name)
    service = unit["Service"]
    assert {k: service.get(k) for k in _HARDENING} == {k: daemon[k] for k in _HARDENING}
    assert service["User"] == "handover"
    assert set(daemon["RestrictAddressFamilies"].split()) <= \
        set(service["RestrictAddressFamilies"].split())
    assert not any(k in service for k in _RT_RIGHTS)
    assert service["CapabilityBoundingSet"] == ""        # empty: no capability at all
    assert service["Type"] == "simple"
    assert service["Restart"] == "on-failure"
    assert unit["Unit"]["StartLimitIntervalSec"] == "0"  # keep retrying a missing daemon
    assert "handover-daemon@%i.service" in unit["Unit"]["After"].split()


def test_the_planner_pulls_in_its_daemon_and_perception_does_not():
    """A planner runs beside its daemon and waits for it (a usage error, exit 2, is not
    retried); perception may run on a PC without one, and exits 2 while the daemon is
    not there, so every exit of it is retried."""
    planner = _unit(UNITS / "handover-planner@.service")
    perception = _unit(UNITS / "handover-perception@.service")
    assert "handover-daemon@%i.service" in planner["Unit"]["Wants"].split()
    assert planner["Service"]["RestartPreventExitStatus"] == "2"
    assert "handover-daemon@" not in perception["Unit"].get("Wants", "")
    assert "RestartPreventExitStatus" not in perception["Service"]


def _exec_argv(path: Path, instance: str) -> list[list[str]]:
    """ExecStart as systemd expands it: once with the unit's own Environment=, and once
    per example line ``#   NAME=value`` of the unit's header comment."""
    service = _unit(path)["Service"]
    text = path.read_text()
    env = {name: value.replace("%i", instance)          # every Environment= line
           for name, value in re.findall(r"^Environment=(\w+)=(.*)$", text, re.M)}
    examples = re.findall(r"^#\s+(HANDOVER_\w+_ARGS)=(.*)$", text, re.M)
    variants = [dict(env)] + [{**env, name: value} for name, value in examples]
    out = []
    for values in variants:
        line = re.sub(r"\$\{(\w+)\}", lambda m: values[m.group(1)], service["ExecStart"])
        argv = []
        for word in line.split()[1:]:                  # $NAME splits into words
            if word.startswith("$"):
                argv += values.get(word[1:], "").split()
            else:
                argv.append(word)
        out.append(argv)
    return out


@pytest.mark.parametrize("name, command", [("handover-daemon@.service", "daemon"),
                                           ("handover-planner@.service", "planner"),
                                           ("handover-perception@.service", "perception")])
def test_every_units_command_line_is_one_the_cli_accepts(name, command):
    parser = build_parser()
    variants = _exec_argv(UNITS / name, "fanuc_lrmate200id7l")
    for argv in variants[1:] if command == "perception" else variants:
        args = parser.parse_args(argv)
        assert args.command == command
        if command != "perception":
            assert args.profile == "/etc/handover/fanuc_lrmate200id7l.toml"
    if command == "perception":
        assert len(variants) >= 3 and {"sim", "realsense"} <= \
            {parser.parse_args(a).source for a in variants[1:]}


def test_systemd_accepts_the_three_units(tmp_path):
    """``systemd-analyze verify`` on instances of the units, ExecStart pointed at this
    installation's ``handover`` and the environment files made optional."""
    handover = Path(sys.executable).parent / "handover"
    for path in UNITS.glob("handover-*@.service"):
        text = path.read_text().replace("/opt/handover/bin/handover", str(handover))
        text = text.replace("EnvironmentFile=/etc", "EnvironmentFile=-/etc")
        (tmp_path / path.name.replace("@.", "@fanuc_lrmate200id7l.")).write_text(text)
    units = sorted(str(p) for p in tmp_path.glob("*.service"))
    assert len(units) == 3
    proc = subprocess.run(["systemd-analyze", "verify", *units], cwd=tmp_path,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr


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
