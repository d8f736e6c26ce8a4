"""Goal-to-first-command latency through Zenoh: a client's goal to the first Stream Motion
command that moves toward it, end to end with a real daemon, rt process and emulator.

Part of ``handover bench loop`` (issue 6). The chain measured is the deployed one:
client (Zenoh client mode) -> daemon (Zenoh RPC queryable or ``goal`` subscriber, checks,
shared-memory goal slot) -> rt process (JPC + JSSA on the next 8 ms status) -> UDP
command -> controller. The commands are timestamped on their way to the emulator by a
UDP relay in this process (``CommandTap``), so the goal's send time and the command's
arrival are read on one clock. The relay is the only thing added to the deployed path
(one loopback hop each way); nothing in the daemon or the rt loop knows it is measured.

For each goal two figures are kept: ``first_command`` (send -> the first command whose
positions move toward the goal arrives at the controller) and ``state_moving`` (send ->
the first published state that reports the goal and a changed ``q``: what a client
watching the state stream sees). Goals alternate between ``rpc/move`` and the ``goal``
topic, which are reported apart.
"""

from __future__ import annotations

import re
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

import msgspec
import numpy as np

from handover.adapters.fanuc import codec as fanuc_codec
from handover.bench.stats import summarize_us
from handover.daemon.profile import load_profile, profile_path
from handover.errors import HandoverError
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.models.human import LAYOUTS
from handover.proto import codec
from handover.proto.keys import RobotKeys
from handover.proto.messages import HumanFrame, JointGoal

__all__ = ["CommandTap", "measure"]

PROFILE_ID = "fanuc_lrmate200id7l"
ROBOT = "fanuc"
# Two poses close enough for a short motion each, far from the joint limits.
POSES = ((0.3, 0.2, -0.1, 0.2, -0.6, 0.4), (-0.1, 0.1, 0.1, -0.2, -0.4, -0.2))
_TOPIC_GOAL_IDS = 1_000_000     # published goals keep their id: far from the daemon's own
_WAIT_S = 3.0                   # a goal whose first command has not come by then is missed


class CommandTap(threading.Thread):
    """A UDP relay between the rt process and the controller that timestamps commands.

    The rt process is pointed at ``address``; everything it sends goes on to the
    controller, everything the controller answers comes back from ``address`` (so the
    rt side's source-address checks hold). Each Gen A command is kept as
    ``(arrival time, positions in deg)``.
    """

    def __init__(self, controller: tuple[str, int]) -> None:
        super().__init__(name="command-tap", daemon=True)
        self._controller = controller
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.connect(controller)
        self.address = self._front.getsockname()
        self._client: tuple[str, int] | None = None
        self._lock = threading.Lock()
        self._commands: list[tuple[float, np.ndarray]] = []
        self._closed = threading.Event()

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._front, selectors.EVENT_READ)
        sel.register(self._back, selectors.EVENT_READ)
        while not self._closed.is_set():
            for key, _ in sel.select(timeout=0.1):
                if key.fileobj is self._front:
                    data, self._client = self._front.recvfrom(2048)
                    t = time.monotonic()
                    self._back.send(data)
                    self._record(t, data)
                else:
                    self._answer()
        sel.close()

    def _answer(self) -> None:
        try:
            data = self._back.recv(2048)
        except ConnectionRefusedError:   # ICMP from a controller not (or no longer) there
            return
        if self._client is not None:
            self._front.sendto(data, self._client)

    def _record(self, t: float, data: bytes) -> None:
        if fanuc_codec.peek_type(data) != fanuc_codec.PacketType.COMMAND:
            return
        try:
            command = fanuc_codec.decode_command(data)
        except fanuc_codec.MalformedPacket:
            return
        with self._lock:
            self._commands.append((t, np.asarray(command.positions[:6], dtype=float)))

    def first_toward(self, t0: float, goal_deg: np.ndarray, timeout_s: float) -> float | None:
        """Arrival time of the first command after ``t0`` that moves toward ``goal_deg``
        from the last command before ``t0``; None if none came within ``timeout_s``."""
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                commands = list(self._commands)
            before = [q for t, q in commands if t < t0]
            if before:
                base = before[-1]
                # float32 on the wire: anything within two ulps of the hold is no motion
                tiny = 2 * np.spacing(np.abs(base).astype(np.float32)).astype(float)
                for t, q in commands:
                    step = q - base
                    if t >= t0 and np.any(np.abs(step) > tiny) and step @ (goal_deg - base) > 0:
                        return t
            time.sleep(0.002)
        return None

    def keep_last(self) -> None:
        """Drop all but the newest command (the next goal's starting point)."""
        with self._lock:
            del self._commands[:-1]

    def close(self) -> None:
        self._closed.set()
        self.join(timeout=2)
        self._front.close()
        self._back.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _profile_file(workdir: Path, robot: tuple[str, int], endpoint: str) -> Path:
    """The shipped FANUC profile pointed at ``robot`` and listening on ``endpoint``."""
    text = profile_path(PROFILE_ID).read_text()
    for pattern, new in ((r'^address = "[^"]*"', f'address = "{robot[0]}"'),
                         (r"^port = \d+", f"port = {robot[1]}"),
                         # mlockall of the whole interpreter outlasts the controller's
                         # command buffer on a small VM; latency does not depend on it
                         (r"^lock_memory = true", "lock_memory = false"),
                         # a loaded 2-core machine can starve the daemon's heartbeat for
                         # the deployed 0.5 s; the latency measured does not depend on it
                         (r"^heartbeat_timeout_s = [0-9.]+", "heartbeat_timeout_s = 2.0"),
                         (r'^config_file = "[^"]*"', 'config_file = ""'),
                         (r"^listen = \[[^\]]*\]", f'listen = ["{endpoint}"]')):
        text, n = re.subn(pattern, new, text, count=1, flags=re.M)
        if n != 1:
            raise RuntimeError(f"{pattern!r} not found in the shipped {PROFILE_ID} profile")
    path = workdir / f"{PROFILE_ID}.toml"
    path.write_text(text)
    return path


def _person() -> HumanFrame:
    """A person standing 2.5 m in front of the robot (kinect_v2 keypoints, every one seen):
    keeps the rt loop out of its protective stop without ever constraining the motion."""
    names = LAYOUTS["kinect_v2"]
    points = []
    for i, name in enumerate(names):
        side = 0.2 if name.endswith("Left") else -0.2 if name.endswith("Right") else 0.0
        points.append((2.5, side, 0.1 + 1.7 * i / (len(names) - 1)))
    n = len(names)
    return HumanFrame(seq=0, t_capture=0.0, t_sent=0.0, layout="kinect_v2",
                      keypoints=tuple(points), confidence=(0.95,) * n,
                      std=((0.004, 0.004, 0.004),) * n, source="bench")


class _Perception(threading.Thread):
    """The person at 30 Hz on the bench's own session."""

    def __init__(self, session) -> None:
        super().__init__(name="bench-perception", daemon=True)
        self._pub = session.declare_publisher(RobotKeys(ROBOT).human)
        self._template = _person()
        self._closed = threading.Event()

    def run(self) -> None:
        seq = 0
        while not self._closed.wait(1 / 30):
            seq += 1
            now = time.monotonic()
            self._pub.put(codec.HUMAN.encode(msgspec.structs.replace(
                self._template, seq=seq, t_capture=now - 0.005, t_sent=now)))

    def close(self) -> None:
        self._closed.set()
        self.join(timeout=2)
        self._pub.undeclare()


class _States:
    """Every published state with its arrival time."""

    def __init__(self, client) -> None:
        self._lock = threading.Lock()
        self._states: list[tuple[float, int, tuple[float, ...]]] = []
        self._sub = client.on_state(self._add)

    def _add(self, state) -> None:
        with self._lock:
            self._states.append((time.monotonic(), state.goal_id, state.q))

    def first_moving(self, t0: float, goal_id: int, q0, timeout_s: float) -> float | None:
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                states = [s for s in self._states if s[0] >= t0]
            for t, gid, q in states:
                if gid == goal_id and max(abs(a - b) for a, b in zip(q, q0)) > 1e-6:
                    return t
            time.sleep(0.002)
        return None

    def latest_q(self):
        with self._lock:
            return self._states[-1][2] if self._states else None

    def close(self) -> None:
        self._sub.close()


def _start_daemon(profile: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "handover", "daemon", "--profile",
                             str(profile), "--allow-non-rt", "--ready-timeout", "30"],
                            stdout=log.open("w"), stderr=subprocess.STDOUT)


def _wait_up(client, daemon: subprocess.Popen, log: Path, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not client.is_alive("daemon"):
        if daemon.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the daemon did not come up (exit {daemon.poll()})")
        time.sleep(0.1)


def _one_goal(i: int, client, goal_pub, tap: CommandTap, states: _States,
              progress: TextIO | None) -> tuple[str, float | None, float | None]:
    q = POSES[i % 2]
    goal_deg = np.rad2deg(urdf_to_fanuc(np.asarray(q)))
    q0 = states.latest_q()
    kind = "rpc" if i % 2 == 0 else "topic"
    t0 = time.monotonic()
    if kind == "rpc":
        goal_id = client.move(q, speed_scale=1.0).goal_id
    else:
        goal_id = _TOPIC_GOAL_IDS + i
        goal_pub.put(codec.GOAL.encode(JointGoal(goal_id=goal_id, t_sent=t0, q=q,
                                                 source="bench")))
    t_command = tap.first_toward(t0, goal_deg, _WAIT_S)
    t_state = states.first_moving(t0, goal_id, q0, _WAIT_S)
    client.wait_for_goal(goal_id, timeout_s=15.0)
    tap.keep_last()
    first = None if t_command is None else t_command - t0
    seen = None if t_state is None else t_state - t0
    if progress:
        def ms(x):
            return "missed" if x is None else f"{x * 1e3:.1f} ms"
        print(f"  goal {i + 1} ({kind}): first command {ms(first)}, state moving {ms(seen)}",
              file=progress, flush=True)
    return kind, first, seen


def _tail(log: Path, lines: int = 6) -> list[str]:
    return log.read_text(errors="replace").splitlines()[-lines:]


def _summary(samples: list[float | None], period_s: float) -> dict:
    got = [s for s in samples if s is not None]
    out = summarize_us(got, period_s) if got else {"n": 0}
    out["missed"] = len(samples) - len(got)
    return out


def measure(controller: tuple[str, int], workdir: Path, goals: int,
            progress: TextIO | None = None) -> dict:
    """Run a daemon against the controller at ``controller`` through a ``CommandTap``,
    send ``goals`` goals, and return the latency figures (µs; the period is Stream
    Motion's 8 ms)."""
    from handover.clients import Connection, HandoverClient
    from handover.clients.connection import open_client_session

    tap = CommandTap(controller)
    tap.start()
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    log = workdir / "daemon.log"
    daemon = _start_daemon(_profile_file(workdir, tap.address, endpoint), log)
    session = client = perception = states = goal_pub = None
    results: list[tuple[str, float | None, float | None]] = []
    error = None
    try:
        session = open_client_session(Connection(connect=(endpoint,)), wait=True)
        client = HandoverClient(ROBOT, session=session, timeout_s=5.0)
        perception = _Perception(session)
        perception.start()
        _wait_up(client, daemon, log)
        states = _States(client)
        goal_pub = session.declare_publisher(RobotKeys(ROBOT).goal)
        # a first move brings the robot to the poses' neighbourhood, not measured
        client.wait_for_goal(client.move(POSES[1], speed_scale=1.0).goal_id, timeout_s=30.0)
        for i in range(goals):
            results.append(_one_goal(i, client, goal_pub, tap, states, progress))
    except (HandoverError, RuntimeError) as exc:
        # the figures so far stand; the reason the run ended early is part of the result
        error = f"{type(exc).__name__}: {exc}"
        if progress:
            print(f"  goal latency ended early: {error}", file=progress, flush=True)
    finally:
        for part in (states, perception):
            if part is not None:
                part.close()
        if goal_pub is not None:
            goal_pub.undeclare()
        if client is not None:
            client.close()
        if session is not None:
            session.close()
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=20)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait(timeout=5)
        tap.close()
    period_s = load_profile(PROFILE_ID).fanuc.period_ms / 1e3   # one Stream Motion cycle
    out: dict = {"goals": goals, "measured": len(results), "error": error,
                 "daemon_exit_code": daemon.returncode, "daemon_log": _tail(log)}
    for kind in ("rpc", "topic"):
        mine = [r for r in results if r[0] == kind]
        out[kind] = {"first_command": _summary([r[1] for r in mine], period_s),
                     "state_moving": _summary([r[2] for r in mine], period_s)}
    out["first_command"] = _summary([r[1] for r in results], period_s)
    return out
