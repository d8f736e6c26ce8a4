"""Security: no credentials in the repository or in what the daemon says; foreign robot
packets ignored by the running daemon; the secured Zenoh deployment end to end.

- Every tracked file is scanned for credential-like assignments, private keys, known
  token formats and credential stores. Outside tests/ only the documented placeholders
  may appear; test fixtures (tests/) may hold made-up passwords but no keys or tokens.
- A FANUC daemon runs on the *secured* Zenoh config (user/password + ACL) with fresh
  random secrets in its config, its users file and its environment (Kortex and Zenoh
  variables). An operator may command it, a viewer may only watch, a wrong password
  reaches nothing; and no secret appears in its stdout/stderr, in status/config replies
  or in its error log, even after refused requests.
- A Kinova daemon on the real Kortex backend resolves credentials from the environment
  and fails to connect (no kortex_api here, no arm): that failure path is where a
  password would leak; its output must not contain it.
- Packets from a foreign address at the running rt loop's Stream Motion socket (spoofed
  statuses, garbage, Starts) change nothing: the goal is reached, no state shows the
  spoofed joints, no alarm, no fault; and the daemon's published state counts every one
  of them (``counters.foreign_packets``).
- Packets spoofed with the robot's own address and port (raw socket, root only):
  malformed ones (short, long, another type, non-finite joints) and stale statuses are
  dropped and counted, exactly, in the published state and in ``handover ctl status``,
  while the goal is reached.
"""

from __future__ import annotations

import json
import os
import math
import re
import secrets
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from daemon_support import DaemonProcess, wait_for, write_profile
from fanuc_support import EmulatorProcess
from handover.adapters.fanuc import codec as fanuc_codec
from handover.bench.reliability import record
from handover.clients import (Connection, HandoverClient, RequestRefused, RequestRejected,
                              RequestTimeout)
from handover.errors import CommunicationError
from handover.deploy import __file__ as _deploy_init
from handover.models.fanuc_coupling import fanuc_to_urdf
from handover.proto.messages import Motion
from handover.proto.rpc import ErrorCode
from reliability.rig import POSES, ROBOT, close_to, connect_when_listening, fanuc_profile

REPO = Path(__file__).resolve().parents[2]
SECURED = Path(_deploy_init).resolve().parent / "zenoh" / "secured.json5"

# Placeholders the documentation names on purpose (they are not credentials).
PLACEHOLDERS = {"set-by-deployment", "..."}
_ASSIGNMENT = re.compile(
    r"""(?ix) \b(password|passwd|pwd|secret|token|api[_-]?key|private[_-]?key)\b ["']?
        \s* [:=] \s* ["']([^"'\s]{1,200})["']""")
_ENV_ASSIGNMENT = re.compile(r"\b[A-Z_]*(?:PASSWORD|SECRET|TOKEN)[A-Z_]*=([^\s\"'$`][^\s\"'`]*)")
_KEYS_AND_TOKENS = re.compile(
    r"-----BEGIN [A-Z ]*PRIVATE KEY-----|AKIA[0-9A-Z]{16}|gh[pousr]_[A-Za-z0-9]{36}"
    r"|xox[abpr]-[A-Za-z0-9-]{10,}|sk-[A-Za-z0-9]{32,}")
_STORES = re.compile(r"(^|/)(id_rsa|id_ed25519|.*\.pem|.*\.key|.*\.p12|.*users.*\.txt"
                     r"|.*credentials.*\.toml|.*\.env)$")


def _tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout
    return [f for f in out.splitlines() if (REPO / f).is_file()]


def test_no_credentials_in_the_tracked_files():
    files = _tracked_files()
    assert len(files) > 50
    found = []
    for name in files:
        if _STORES.search(name):
            found.append(f"{name}: a credential store is tracked")
        try:
            text = (REPO / name).read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue                     # binary data (meshes, recordings)
        for number, line in enumerate(text.splitlines(), start=1):
            where = f"{name}:{number}"
            if _KEYS_AND_TOKENS.search(line):
                found.append(f"{where}: key or token")
            if name.startswith("tests/"):
                continue                 # made-up fixture passwords are fine in tests
            for m in _ASSIGNMENT.finditer(line):
                if m.group(2) not in PLACEHOLDERS:
                    found.append(f"{where}: {m.group(1)} = {m.group(2)[:3]}...")
            for m in _ENV_ASSIGNMENT.finditer(line):
                if m.group(1) not in PLACEHOLDERS:
                    found.append(f"{where}: {m.group(0)[:40]}")
    assert not found, "\n".join(found)
    record("security", "repository credential scan", count=len(files), outcome="clean")


def test_the_scan_finds_what_it_looks_for():
    """The patterns are not vacuous: each kind of leak is caught."""
    assert _ASSIGNMENT.search('password = "hunter22"')
    assert _ASSIGNMENT.search('  password: "s3cr3t-value",')
    assert _ASSIGNMENT.search("api_key='abc123'")
    assert not _ASSIGNMENT.search('password_env = "HANDOVER_KORTEX_PASSWORD"')
    assert _ENV_ASSIGNMENT.search("Environment=HANDOVER_KORTEX_PASSWORD=hunter22")
    assert not _ENV_ASSIGNMENT.search("HANDOVER_KORTEX_PASSWORD=$SECRET")
    assert not _ENV_ASSIGNMENT.search("as `HANDOVER_ZENOH_PASSWORD=`.")
    assert _KEYS_AND_TOKENS.search("-----BEGIN OPENSSH " + "PRIVATE KEY-----")
    assert _STORES.search("deploy/zenoh/zenoh-users.txt")


# ---------------------------------------------------------------- secrets stay secret

def _secret(kind: str) -> str:
    return f"{kind}-{secrets.token_hex(12)}"


def _leaks(text: str, secrets_: dict[str, str]) -> list[str]:
    return [name for name, value in secrets_.items() if value in text]


@pytest.fixture
def secured_daemon(tmp_path, monkeypatch):
    """A FANUC daemon on the secured Zenoh config, secrets everywhere a deployment puts them."""
    keep = {"daemon": _secret("daemon"), "operator": _secret("op"), "viewer": _secret("view"),
            "kortex": _secret("kortex"), "zenoh_env": _secret("zenv")}
    users = tmp_path / "zenoh-users.txt"
    users.write_text(f"operator:{keep['operator']}\nviewer:{keep['viewer']}\n"
                     f"handover-daemon:{keep['daemon']}\n")
    users.chmod(0o600)
    zenoh_file = tmp_path / "secured.json5"
    zenoh_file.write_text(SECURED.read_text()
                          .replace('"set-by-deployment"', json.dumps(keep["daemon"]))
                          .replace('"/etc/handover/zenoh-users.txt"', json.dumps(str(users))))
    monkeypatch.setenv("HANDOVER_KORTEX_USERNAME", "admin")
    monkeypatch.setenv("HANDOVER_KORTEX_PASSWORD", keep["kortex"])
    monkeypatch.setenv("HANDOVER_ZENOH_USER", "operator")
    monkeypatch.setenv("HANDOVER_ZENOH_PASSWORD", keep["zenoh_env"])
    emulator = EmulatorProcess(tmp_path)
    profile, endpoint = fanuc_profile(tmp_path, emulator)
    profile.write_text(profile.read_text().replace('config_file = ""',
                                                   f'config_file = "{zenoh_file}"'))
    daemon = DaemonProcess(profile, endpoint, ROBOT, tmp_path / "daemon.log")
    yield daemon, endpoint, keep
    daemon.close()
    emulator.kill()


def _login(endpoint: str, user: str, password: str) -> HandoverClient:
    return HandoverClient(ROBOT, Connection(connect=(endpoint,), user=user, password=password),
                          timeout_s=3.0)


@pytest.mark.integration
def test_secured_daemon_obeys_its_acl_and_never_shows_a_secret(secured_daemon):
    daemon, endpoint, keep = secured_daemon
    operator = connect_when_listening(daemon,
                                      lambda: _login(endpoint, "operator", keep["operator"]))
    viewer = _login(endpoint, "viewer", keep["viewer"])
    said: list[str] = []
    try:
        daemon.wait_ready(operator)
        for verb in ("status", "config"):
            said.append(operator.request(operator.keys.rpc(verb), b"").decode("latin-1"))
        for q in ((0.0,) * 5, (9.0,) * 6):
            with pytest.raises(RequestRejected):
                operator.move(q)
        goal = operator.move(POSES[0]).goal_id        # accepted (held: no person is seen)
        assert goal >= 1
        said.append(repr(operator.status()))
        assert viewer.status().robot == ROBOT         # a viewer may watch ...
        with pytest.raises(RequestRefused):
            viewer.move(POSES[1])                     # ... but not command
        with pytest.raises(CommunicationError) as err:  # a wrong password reaches nothing:
            _login(endpoint, "operator", "guessed-" + keep["operator"][:4]).status()
        assert not isinstance(err.value, (RequestRefused, RequestTimeout))  # not even alive
        assert operator.status().state.goal_id == goal
    finally:
        for client in (operator, viewer):
            client.close()
    assert daemon.terminate() == 0
    said.append(daemon.log())
    leaks = {name for text in said for name in _leaks(text, keep)}
    assert not leaks, f"secrets {sorted(leaks)} appear in the daemon's output or replies"
    assert "bringing the robot to rest" in said[-1]   # the log was really captured
    record("security", "secured daemon: ACL and secrets", count=len(keep), outcome="clean")


@pytest.mark.integration
def test_kortex_credentials_stay_out_of_a_failing_daemons_output(tmp_path, monkeypatch):
    password = _secret("kortex")
    monkeypatch.setenv("HANDOVER_KORTEX_USERNAME", "admin")
    monkeypatch.setenv("HANDOVER_KORTEX_PASSWORD", password)
    profile, endpoint = write_profile(tmp_path, "kinova_gen3_7dof", {
        r"^lock_memory = true": "lock_memory = false",
        r'^address = "[^"]*"': 'address = "127.0.0.1"',     # nothing listens: no arm here
    })
    daemon = DaemonProcess(profile, endpoint, "gen3", tmp_path / "daemon.log")
    try:
        code = daemon.proc.wait(timeout=60)
    finally:
        daemon.close()
    log = daemon.log_path.read_text()
    assert code != 0 and log.strip(), log        # it failed, and said why
    assert password not in log, "the Kortex password appears in the daemon's output"
    record("security", "kortex credentials on a failed start", outcome="clean",
           exit_code=code)


# ---------------------------------------------------------------- foreign robot packets

def _udp_port_of(pid: int) -> int:
    """The local port of the one UDP socket process ``pid`` holds.

    The rt process has no Zenoh session, so its only UDP socket is the Stream Motion
    client's."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        target = os.readlink(f"/proc/{pid}/fd/{fd}")
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    with open(f"/proc/{pid}/net/udp") as f:
        ports = [int(fields[1].rsplit(":", 1)[1], 16)
                 for fields in (line.split() for line in f.readlines()[1:])
                 if fields[9] in inodes]
    assert len(ports) == 1, f"process {pid} holds UDP sockets on ports {ports}"
    return ports[0]


@pytest.mark.integration
def test_foreign_packets_at_the_running_rt_loop_change_nothing(fanuc_rig):
    rig = fanuc_rig
    status = rig.client.status()
    port = _udp_port_of(status.rt_pid)
    spoof_deg = (50.0,) * 9
    packets = [
        fanuc_codec.encode_status(fanuc_codec.Status(
            seq=status.state.seq + 10_000 + i, status=0x0F, time_stamp_ms=0,
            cartesian=fanuc_codec.ZERO9, joints=spoof_deg, current=fanuc_codec.ZERO9))
        for i in range(100)]
    packets += [fanuc_codec.encode_start(1), b"\x00" * 131, os.urandom(132), b""] * 25
    goal = POSES[1] if close_to(status.state.q, POSES[0]) else POSES[0]
    strangers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    states = []
    before = rig.counters()
    sub = rig.client.on_state(states.append)
    try:
        goal_id = rig.client.move(goal).goal_id
        for i, data in enumerate(packets):
            strangers[i % 3].sendto(data, ("127.0.0.1", port))
            time.sleep(0.002)
        reached = wait_for(rig.client, lambda s: close_to(s.q, goal), 15, "the goal")
    finally:
        sub.close()
        for s in strangers:
            s.close()
    assert reached.goal_id == goal_id and reached.motion in (Motion.MOVING, Motion.IDLE)
    counted = rig.wait_counter("foreign_packets", before.foreign_packets + len(packets))
    assert counted - before.foreign_packets == len(packets)
    after = rig.counters()
    assert after.malformed_packets == before.malformed_packets     # none from the robot
    spoof_q = fanuc_to_urdf(np.deg2rad(spoof_deg[:6]))
    spoofed = [s for s in states if close_to(s.q, spoof_q, 0.05)]
    assert states and not spoofed, spoofed[:2]
    assert not rig.bad_events, rig.bad_events
    with pytest.raises(RequestRejected) as err:      # and the daemon still checks goals
        rig.client.move((9.0,) * 6)
    assert err.value.code is ErrorCode.OUT_OF_LIMITS
    record("security", "foreign packets at the rt loop", count=len(packets),
           outcome="ignored")


def _udp_from(source: tuple[str, int], port: int, payload: bytes) -> bytes:
    """A UDP datagram (header + payload) that claims to come from ``source``; checksum 0
    (none, allowed on IPv4)."""
    return struct.pack("!HHHH", source[1], port, 8 + len(payload), 0) + payload


def _raw_udp_socket() -> socket.socket:
    try:
        return socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_UDP)
    except PermissionError:
        pytest.skip("spoofing the robot's address needs a raw socket (root or CAP_NET_RAW)")


def _robot_address_garbage() -> tuple[list[bytes], list[bytes]]:
    """(malformed datagrams, stale statuses) as the robot's own address might send them."""
    def status(seq: int, joints_deg) -> bytes:
        return fanuc_codec.encode_status(fanuc_codec.Status(
            seq=seq, status=0x0F, time_stamp_ms=0, cartesian=fanuc_codec.ZERO9,
            joints=tuple(joints_deg) + (0.0,) * 3, current=fanuc_codec.ZERO9))
    good = status(10**6, (0.0,) * 6)          # never sent whole: cut, padded, retyped
    wrong_type = struct.pack(">I", 99) + good[4:]
    non_finite = [status(10**6 + i, (0.0, math.nan, 0.0, math.inf, 0.0, 0.0))
                  for i in range(20)]
    malformed = ([b"\x00" * 131, good[:-1], good + b"\x00", wrong_type] * 20) + non_finite
    stale = [status(1 + i, (10.0,) * 6) for i in range(30)]   # seqs long since answered
    return malformed, stale


def _ctl_status_json(endpoint: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "handover.clients.cli.main", "ctl", "--robot",
                           ROBOT, "--connect", endpoint, "--json", "status"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[0])


@pytest.mark.integration
def test_malformed_and_stale_packets_from_the_robot_address_are_counted_in_the_state(fanuc_rig):
    rig = fanuc_rig
    raw = _raw_udp_socket()
    status = rig.client.status()
    port = _udp_port_of(status.rt_pid)
    malformed, stale = _robot_address_garbage()
    goal = POSES[1] if close_to(status.state.q, POSES[0]) else POSES[0]
    before = rig.counters()
    try:
        goal_id = rig.client.move(goal).goal_id
        for payload in malformed + stale:
            raw.sendto(_udp_from(rig.emulator.address, port, payload), ("127.0.0.1", 0))
            time.sleep(0.002)
        reached = wait_for(rig.client, lambda s: close_to(s.q, goal), 15, "the goal")
    finally:
        raw.close()
    assert reached.goal_id == goal_id and not rig.bad_events, rig.bad_events
    rig.wait_counter("stale_statuses", before.stale_statuses + len(stale))
    after = rig.counters()
    assert after.malformed_packets - before.malformed_packets == len(malformed)
    assert after.stale_statuses - before.stale_statuses == len(stale)
    assert after.foreign_packets == before.foreign_packets       # they carried its address
    shown = _ctl_status_json(rig.endpoint)["state"]["counters"]
    assert shown["malformed_packets"] == after.malformed_packets
    assert shown["stale_statuses"] == after.stale_statuses
    record("security", "malformed packets with the robot's address", count=len(malformed)
           + len(stale), outcome="counted_and_ignored",
           malformed=after.malformed_packets - before.malformed_packets,
           stale=after.stale_statuses - before.stale_statuses)
