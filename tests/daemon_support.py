"""Helpers for the daemon's integration tests: real processes, loopback Zenoh, free ports.

``DaemonProcess`` runs ``handover daemon`` on a profile rewritten to point at a robot
stand-in and at a free Zenoh port; ``HumanPublisher`` plays perception, publishing a
standing person far from the robot at 30 Hz until paused.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from conftest import free_port, zenoh_peer
from handover.clients import Connection, HandoverClient
from handover.errors import CommunicationError
from handover.models.human import LAYOUTS
from handover.proto import codec
from handover.proto.keys import RobotKeys
from handover.proto.messages import HumanFrame

CONFIG_DIR = Path(__file__).resolve().parents[1] / "deploy" / "config"


def write_profile(tmp_path: Path, robot_id: str, replacements: dict[str, str]) -> tuple[Path, str]:
    """The shipped profile with ``replacements`` (regex -> text, each must match once),
    its Zenoh config file dropped and a free listen port; returns (path, endpoint)."""
    text = (CONFIG_DIR / f"{robot_id}.toml").read_text()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    replacements = {**replacements,
                    r'config_file = "[^"]*"': 'config_file = ""',
                    r'listen = \["tcp/127\.0\.0\.1:\d+"\]': f'listen = ["{endpoint}"]'}
    for pattern, new in replacements.items():
        text, n = re.subn(pattern, new, text, count=1, flags=re.M)
        assert n == 1, f"{pattern!r} not in {robot_id}.toml"
    path = tmp_path / f"{robot_id}.toml"
    path.write_text(text)
    return path, endpoint


def stand_in_profile(tmp_path: Path, robot_id: str, host: str, port: int,
                     extra: dict[str, str] | None = None) -> tuple[Path, str]:
    """The shipped profile pointed at a robot stand-in on ``host:port``."""
    return write_profile(tmp_path, robot_id, {
        r'^address = "[^"]*"': f'address = "{host}"',
        r"^port = \d+": f"port = {port}",
        # mlockall of the whole interpreter takes longer than the FANUC controller's
        # command buffer on a small VM; a test run needs no locked memory
        r"^lock_memory = true": "lock_memory = false",
        # unpinned, as handover demo runs it: on 2 cores, rt loops pinned to one CPU (the
        # deployment) starve the stand-ins and the test runner beside them. The shipped
        # SCHED_FIFO priority stays where the test runs as root (else the daemon runs at
        # normal priority, --allow-non-rt): at normal priority, another test's processes
        # pre-empted the 1 kHz loop for several 8 ms periods on a loaded CI machine and the
        # emulated controller stopped on a buffer underflow (MOTN-603) in the fuzz rig and
        # the daemon-SIGKILL test.
        r"^cpu = \d+": "# cpu: not pinned in tests",
        **(extra or {})})


def connect_when_listening(daemon: "DaemonProcess", make, timeout_s: float = 25.0):
    """``make()`` once it stops failing to connect; the error if the daemon died or its
    endpoint stayed closed for ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return make()
        except CommunicationError:
            if daemon.proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class DaemonProcess:
    """``handover daemon --allow-non-rt`` in its own process."""

    def __init__(self, profile: Path, endpoint: str, robot: str, log: Path) -> None:
        self.endpoint = endpoint
        self.robot = robot
        self.log_path = log
        self._log = log.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handover.clients.cli.main", "daemon", "--profile",
             str(profile), "--allow-non-rt", "--ready-timeout", "20"],
            stdout=self._log, stderr=subprocess.STDOUT)

    def client(self, timeout_s: float = 2.0, connection: Connection | None = None,
               wait_s: float = 25.0) -> HandoverClient:
        """A client, as soon as the daemon's endpoint accepts it (clients connect in Zenoh
        client mode, which fails at once while nobody listens yet)."""
        connection = connection or Connection(connect=(self.endpoint,))
        return connect_when_listening(
            self, lambda: HandoverClient(self.robot, connection, timeout_s=timeout_s), wait_s)

    def wait_ready(self, client: HandoverClient, timeout_s: float = 25.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not client.is_alive("daemon"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"daemon not ready (exit {self.proc.poll()}):\n{self.log()}")
            time.sleep(0.1)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def terminate(self, timeout_s: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)

    def close(self) -> None:
        self.kill()
        self._log.close()


class DaemonRig:
    """A daemon for ``robot_id`` talking to a stand-in at ``host:port``, a client, and a
    perception stand-in; ``extra`` are further profile replacements."""

    def __init__(self, tmp_path: Path, robot_id: str, robot: str, host: str, port: int,
                 extra: dict[str, str] | None = None) -> None:
        profile, endpoint = stand_in_profile(tmp_path, robot_id, host, port, extra)
        self.daemon = DaemonProcess(profile, endpoint, robot, tmp_path / "daemon.log")
        self.client = self.daemon.client()
        self.daemon.wait_ready(self.client)
        self.human = HumanPublisher(endpoint, robot)

    def close(self) -> None:
        self.human.close()
        self.client.close()
        self.daemon.close()


# A standing person, kinect_v2 keypoints relative to the pelvis (m): x forward, z up.
_BODY = {
    "SpineBase": (0, 0, 0), "SpineMid": (0, 0, 0.25), "SpineShoulder": (0, 0, 0.45),
    "Neck": (0, 0, 0.5), "Head": (0, 0, 0.68),
    "ShoulderLeft": (0, 0.2, 0.45), "ElbowLeft": (0, 0.25, 0.17), "WristLeft": (0, 0.27, -0.08),
    "HandLeft": (0, 0.27, -0.14), "HandTipLeft": (0, 0.27, -0.2), "ThumbLeft": (0.03, 0.25, -0.15),
    "ShoulderRight": (0, -0.2, 0.45), "ElbowRight": (0, -0.25, 0.17),
    "WristRight": (0, -0.27, -0.08), "HandRight": (0, -0.27, -0.14),
    "HandTipRight": (0, -0.27, -0.2), "ThumbRight": (0.03, -0.25, -0.15),
    "HipLeft": (0, 0.1, 0), "KneeLeft": (0, 0.1, -0.45), "AnkleLeft": (0, 0.1, -0.85),
    "FootLeft": (0.1, 0.1, -0.9), "HipRight": (0, -0.1, 0), "KneeRight": (0, -0.1, -0.45),
    "AnkleRight": (0, -0.1, -0.85), "FootRight": (0.1, -0.1, -0.9),
}


def standing_person(pelvis=(2.5, 0.0, 0.1)) -> tuple[tuple[float, float, float], ...]:
    """Kinect v2 keypoints of a person standing with the pelvis at ``pelvis`` (base frame)."""
    p = np.asarray(pelvis, dtype=float)
    return tuple(tuple(float(x) for x in p + np.asarray(_BODY[name], dtype=float))
                 for name in LAYOUTS["kinect_v2"])


class HumanPublisher:
    """Perception's stand-in: a person 2.5 m in front of the robot, 30 frames/s."""

    def __init__(self, endpoint: str, robot: str, period_s: float = 1 / 30) -> None:
        self._session = zenoh_peer(connect=[endpoint])
        self._pub = self._session.declare_publisher(RobotKeys(robot).human)
        self._period_s = period_s
        self._running = threading.Event()
        self._running.set()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="human-publisher", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        keypoints = standing_person()
        n = len(keypoints)
        seq = 0
        while not self._closed.wait(self._period_s):
            if not self._running.is_set():
                continue
            now = time.monotonic()
            seq += 1
            frame = HumanFrame(seq=seq, t_capture=now - 0.01, t_sent=now, layout="kinect_v2",
                               keypoints=keypoints, confidence=(0.95,) * n,
                               std=((0.004, 0.004, 0.004),) * n, source="test")
            self._pub.put(codec.HUMAN.encode(frame))

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2)
        self._pub.undeclare()
        self._session.close()


def wait_for(client: HandoverClient, predicate, timeout_s: float, what: str):
    """The first state for which ``predicate(state)`` holds; AssertionError after timeout."""
    deadline = time.monotonic() + timeout_s
    last = None
    for state in client.states(timeout_s=timeout_s):
        last = state
        if predicate(state):
            return state
        if time.monotonic() > deadline:
            break
    raise AssertionError(f"timed out waiting for {what}; last state: {last}")


def at_rest(state, tolerance: float = 1e-3) -> bool:
    return max(abs(v) for v in state.dq) < tolerance


def pid_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie counts as ended)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
