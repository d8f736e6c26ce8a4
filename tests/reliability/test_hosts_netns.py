"""Perception, daemon and client on three test hosts; links cut and restored mid-motion.

Hosts are network namespaces this test creates, joined by veth links in TEST-NET-1
(``reliability.netns``): ``perception`` runs ``handover perception --source sim``, ``control``
runs the FANUC emulator and ``handover daemon`` (listening on its two link addresses),
``client`` runs the client library (``netns_client.py``). Zenoh connects them through
explicit endpoints only. What must hold:

- perception link down mid-motion: no state ever shows the robot moving on human data
  older than the staleness bound; it ends in a protective stop at rest, and stays there;
- the daemon drops the dead perception session (lease), and when the link comes back
  perception reconnects by itself (a new TCP connection), fresh frames resume the motion
  and the same goal is reached;
- client link down mid-motion: the robot carries on (a client is not a safety input),
  and the client's session reconnects by itself and sees the goal reached.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from daemon_support import DaemonProcess
from fanuc_support import EmulatorProcess
from handover.bench.reliability import record
from handover.daemon.profile import load_profile
from reliability.netns import TestHosts, unavailable_reason
from reliability.rig import ROBOT, close_to, fanuc_profile

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

_REASON = unavailable_reason()
# Every process of the test declares a 1 s lease (perception through
# HANDOVER_ZENOH_CONFIG, as a deployment would): the daemon drops a dead session once
# the *peer's* lease has run out, so with Zenoh's default (10 s) the cut waited 10 s.
_LEASE_MS = 1000
FAR = (1.0, 0.4, 0.3, 0.8, -1.0, 1.2)
BACK = (0.1, 0.1, 0.0, 0.1, -0.6, 0.1)
_HERE = Path(__file__).resolve().parent

_SCENE = """\
name = "standing far, for an hour"
robot = "fanuc_lrmate200id7l"
sensor = "kinect_v2"
lighting = "bright"

[person]
position = [2.5, 0.0]
facing = [0.0, 0.0]

[noise]
dropout_rate = 0.0
false_detection_rate = 0.0

[[timeline]]
action = "stand"
duration_s = 3600.0
"""


class Remote:
    """A process on a test host whose stdout is JSON lines, read by a thread."""

    def __init__(self, cmd: list[str], log: Path, stdin: bool = False,
                 env: dict[str, str] | None = None) -> None:
        self._log = log.open("w")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE if stdin else None,
                                     stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env={**os.environ, **(env or {})})
        self.lines: queue.Queue = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def send(self, **command) -> None:
        self.proc.stdin.write(json.dumps(command) + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()


class Watch:
    """Everything the client host saw, and waits on it."""

    def __init__(self, client: Remote) -> None:
        self.client = client
        self.states: list[dict] = []
        self.events: list[dict] = []
        self.replies: list[dict] = []

    def until(self, predicate, timeout_s: float, what: str) -> dict:
        """The first new line (state, event, reply) for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.client.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            {"state": self.states, "event": self.events}.get(line["type"],
                                                           self.replies).append(line)
            if predicate(line):
                return line
        last = self.states[-1] if self.states else None
        raise AssertionError(f"timed out waiting for {what}; last state {last}")

    def state(self, predicate, timeout_s: float, what: str) -> dict:
        return self.until(lambda x: x["type"] == "state" and predicate(x), timeout_s, what)

    def move(self, q) -> int:
        self.client.send(op="move", q=list(q))
        reply = self.until(lambda x: x["type"] in ("reply", "refused"), 10, "move reply")
        assert reply["type"] == "reply", reply
        return reply["goal_id"]


def _moving(s: dict) -> bool:
    return s["motion"] == "moving" and max(map(abs, s["dq"])) > 0.1


def _at_rest(s: dict) -> bool:
    return max(map(abs, s["dq"])) < 1e-3


def _breaches(states: list[dict], margin_m: float) -> int:
    """States in which the robot was closer to the person than the safety margin."""
    return sum(1 for s in states if s["min_distance"] is not None and s["min_distance"] < margin_m)


def _wait(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def hosts():
    if _REASON:
        pytest.skip(_REASON)
    net = TestHosts(f"hv{time.monotonic_ns() % 10**5}")
    yield net
    net.close()


def test_links_cut_mid_motion_stop_safely_and_reconnect_by_themselves(hosts, tmp_path):
    perception_host, control, client_host = (hosts.host(r) for r in ("perc", "ctl", "cli"))
    (perc_dev, perc_addr), (_, perception_addr) = hosts.link(control, perception_host)
    (cli_dev, cli_addr), _ = hosts.link(control, client_host)
    zenoh_config = tmp_path / "lease.json5"
    zenoh_config.write_text(json.dumps(
        {"transport": {"link": {"tx": {"lease": _LEASE_MS, "keep_alive": 4}}}}))
    cleanup = []
    try:
        with hosts.inside(control):
            emulator = EmulatorProcess(tmp_path)
            cleanup.append(emulator.kill)
            profile, endpoint = fanuc_profile(tmp_path, emulator)
            port = int(endpoint.rsplit(":", 1)[1])
            text = profile.read_text().replace(
                f'listen = ["{endpoint}"]',
                f'listen = ["tcp/{perc_addr}:{port}", "tcp/{cli_addr}:{port}"]').replace(
                'config_file = ""', f'config_file = "{zenoh_config}"')
            profile.write_text(text)
            loaded = load_profile(profile)
            max_age_s, margin_m = loaded.rt.human_max_age_s, loaded.safety.margin_m
            daemon = DaemonProcess(profile, endpoint, ROBOT, tmp_path / "daemon.log")
            cleanup.append(daemon.close)
        _wait(lambda: "up; rt pid" in daemon.log() or daemon.proc.poll() is not None,
              30, "the daemon")
        assert daemon.proc.poll() is None, daemon.log()
        scene = tmp_path / "scene.toml"
        scene.write_text(_SCENE)
        with hosts.inside(perception_host):
            perception = Remote([sys.executable, "-m", "handover.clients.cli.main", "perception",
                                 "--source", "sim", "--scenario", str(scene), "--robot", ROBOT,
                                 "--connect", f"tcp/{perc_addr}:{port}"],
                                tmp_path / "perception.log",
                                env={"HANDOVER_ZENOH_CONFIG": str(zenoh_config)})
            cleanup.append(perception.close)
        with hosts.inside(client_host):
            client = Remote([sys.executable, str(_HERE / "netns_client.py"), ROBOT,
                             f"tcp/{cli_addr}:{port}", str(zenoh_config)],
                            tmp_path / "client.log", stdin=True)
            cleanup.append(client.close)
        watch = Watch(client)
        watch.until(lambda x: x["type"] == "ready", 20, "the client")
        watch.state(lambda s: s["human_age_s"] is not None and s["motion"] == "idle", 20,
                    "fresh human data over the perception link")
        def peers(of_perception: bool) -> set:
            return {(a, p) for a, p in hosts.tcp_peers(control, port)
                    if (a == perception_addr) == of_perception}

        first_peer = _wait(lambda: peers(True), 5, "perception's connection")

        # -- perception link cut mid-motion -----------------------------------------------
        goal = watch.move(FAR)
        watch.state(_moving, 10, "motion under way")
        hosts.set_link(control, perc_dev, up=False)
        cut_at, cut_time = len(watch.states), time.monotonic()
        stopped = watch.state(lambda s: s["motion"] == "protective_stop" and _at_rest(s), 10,
                              "a protective stop at rest")
        assert not close_to(stopped["q"], FAR)
        # within a few leases of perception's own (1 s; Zenoh's default would be 10 s)
        _wait(lambda: not peers(True), 5 * _LEASE_MS / 1000,
              "the daemon to drop the dead perception session")
        held = watch.state(lambda s: True, 2, "a state while the link is down")
        assert held["motion"] == "protective_stop" and close_to(held["q"], stopped["q"], 1e-3)
        hosts.set_link(control, perc_dev, up=True)
        restored = time.monotonic()
        second_peer = _wait(lambda: peers(True), 30, "perception to reconnect")
        reconnect_s = time.monotonic() - restored
        assert second_peer.isdisjoint(first_peer), "the old connection survived the cut"
        arrived = watch.state(lambda s: close_to(s["q"], FAR), 20, "the goal after resuming")
        assert arrived["goal_id"] == goal
        during = watch.states[cut_at:]
        first_stop = next(s for s in during if s["motion"] == "protective_stop")
        assert first_stop["human_age_s"] is None or first_stop["human_age_s"] > max_age_s
        kinds = [e["kind"] for e in watch.events]
        assert "protective_stop" in kinds and "resumed" in kinds[kinds.index("protective_stop"):]
        stale_moving = [s for s in watch.states if s["motion"] == "moving"
                        and s["human_age_s"] is not None and s["human_age_s"] > max_age_s + 0.01]
        assert not stale_moving, stale_moving[:3]
        record("host_link", "perception link cut mid-motion", outcome="stopped_safely_resumed",
               distance_breaches=_breaches(watch.states, margin_m),
               first_stop_human_age_s=first_stop["human_age_s"],
               human_max_age_s=max_age_s,
               link_down_s=round(restored - cut_time, 2), reconnect_s=round(reconnect_s, 2),
               states_seen=len(during))

        # -- client link cut mid-motion ---------------------------------------------------
        goal = watch.move(BACK)
        watch.state(_moving, 10, "motion under way")
        hosts.set_link(control, cli_dev, up=False)
        _wait(lambda: not peers(False), 20 * _LEASE_MS / 1000,
              "the daemon to drop the dead client session")
        hosts.set_link(control, cli_dev, up=True)
        seen = watch.state(lambda s: close_to(s["q"], BACK), 30,
                           "the client to reconnect and see the goal reached")
        assert seen["goal_id"] == goal
        record("host_link", "client link cut mid-motion", outcome="completed",
               distance_breaches=_breaches(watch.states, margin_m))

        assert daemon.terminate() == 0, daemon.log()
        report = emulator.finish()
        assert report["alarms"] == [], report["alarms"]
    finally:
        for stop in reversed(cleanup):
            stop()
