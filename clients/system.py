"""The handover system as real processes on loopback Zenoh: bring-up in order, shutdown
in reverse.

``handover demo`` (one handover, recorded) and ``handover bench soak`` (many, watched)
run the same system, so they start it the same way:

    handover sim-robot fanuc|kinova        the robot (FANUC emulator over UDP, fake Gen3 over TCP)
    handover daemon --allow-non-rt         rt loop + RPC + telemetry, listening on a free port
    handover planner                       the handover state machine, g() and f()
    handover perception --source sim       a scenario's person, seen through a noisy sensor

Each ``Child`` runs in its own session and gets SIGTERM if the parent dies
(``PR_SET_PDEATHSIG``). ``System.stop_all`` stops them in the reverse order of their
start: the person, the planner, the daemon (which brings the robot to rest and ends its
session), the stand-in (which then writes its report). The profile the daemon and the
planner load is derived from the shipped one (``derived_profile``).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from handover.errors import CommunicationError, ConfigError

__all__ = ["ROBOTS", "DemoRobot", "default_scenario", "Child", "System", "free_tcp_port",
           "wait_until", "set_key", "derived_profile", "home_of", "signals_ignored"]

_PR_SET_PDEATHSIG = 1
# Deferred while a child is being started (``System.start``): Ctrl-C, and SIGTERM that the
# commands map onto it.
_DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)

@dataclass(frozen=True)
class DemoRobot:
    """What one ``--robot`` choice runs: the shipped profile and the default scenario."""

    profile: str
    scenario: str


ROBOTS = {
    "fanuc": DemoRobot(profile="fanuc_lrmate200id7l", scenario="fanuc_tool_handover.toml"),
    "kinova": DemoRobot(profile="kinova_gen3_7dof", scenario="kinova_workpiece_handover.toml"),
}


def default_scenario(robot: str) -> Path:
    """The scenario shipped for ``robot`` (package data under handover/deploy/scenarios)."""
    import handover.deploy

    return Path(handover.deploy.__file__).resolve().parent / "scenarios" / ROBOTS[robot].scenario


# ----------------------------------------------------------------------------- processes
def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent goes away, however it goes."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


@contextlib.contextmanager
def _signals_handled(handler):
    """Ctrl-C (and SIGTERM) go to ``handler`` inside the block; yields the handlers before
    (none outside the main thread, where signals are not ours to change)."""
    try:
        previous = {sig: signal.signal(sig, handler) for sig in _DEFERRED_SIGNALS}
    except ValueError:                 # not the main thread
        previous = {}
    try:
        yield previous
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def signals_ignored():
    """Ignore Ctrl-C (and SIGTERM) inside the block: a shutdown that must finish, since a
    second Ctrl-C must not leave children behind."""
    return _signals_handled(signal.SIG_IGN)


@contextlib.contextmanager
def _signals_deferred():
    """Run the block with Ctrl-C (and SIGTERM) noted, then acted on as the handlers before
    would have, once the block is done. Python runs signal handlers in the main thread, so
    this holds whichever thread the kernel delivers the signal to (Zenoh's threads are
    many); blocking the signal in this thread's mask would not."""
    pending: list[int] = []
    with _signals_handled(lambda signum, _frame: pending.append(signum)) as previous:
        yield
    for sig in dict.fromkeys(pending):
        handler = previous[sig]
        if callable(handler):
            handler(sig, None)         # KeyboardInterrupt, from Python's or our own handler
        elif handler == signal.SIG_DFL:
            signal.raise_signal(sig)


class Child:
    """One ``handover`` sub-command in its own process group, its output in a log file."""

    def __init__(self, name: str, args: list[str], log_dir: Path, *, pipe_stdout: bool = False):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("w", encoding="utf-8")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "handover", *args], stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipe_stdout else self._log, stderr=self._log,
            start_new_session=True, preexec_fn=_die_with_parent)
        self.exit_code: int | None = None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def read_line(self, timeout_s: float) -> str:
        """The child's next stdout line (``pipe_stdout``); '' on timeout or exit."""
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            if not sel.select(timeout_s):
                return ""
        line = self.proc.stdout.readline().decode("utf-8", "replace")
        self._log.write(line)
        self._log.flush()
        return line

    def stop(self, timeout_s: float) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; the exit code (-N: killed by N)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.exit_code = self.proc.returncode
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()
        return self.exit_code

    def tail(self, lines: int = 8) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout_s: float, what: str, children: list[Child]) -> None:
    """Poll ``predicate`` until true; fail naming ``what`` (and a child that died)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        for child in children:
            if not child.alive():
                raise CommunicationError(f"{child.name} exited with {child.proc.returncode} "
                                         f"while waiting for {what}:\n{child.tail()}")
        if time.monotonic() > deadline:
            raise CommunicationError(f"{what} not ready after {timeout_s:.0f} s")
        time.sleep(0.05)


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


# ----------------------------------------------------------------------------- inputs
def set_key(text: str, section: str | None, key: str, value: str) -> str:
    """``key = value`` in ``[section]`` (None: the top level) of a TOML text: the line
    replaced if present, else added at the start of the section."""
    headers = list(re.finditer(r"^\[.*\]\s*(#.*)?$", text, flags=re.M))
    if section is None:
        start, end = 0, headers[0].start() if headers else len(text)
    else:
        match = next((m for m in headers if m.group(0).split("]")[0] == f"[{section}"), None)
        if match is None:
            raise ConfigError(f"no [{section}] section to set {key} in", field=section)
        following = [m.start() for m in headers if m.start() > match.start()]
        start, end = match.end() + 1, following[0] if following else len(text)
    body, n = re.subn(rf"^{re.escape(key)}\s*=.*$", f"{key} = {value}", text[start:end],
                      count=1, flags=re.M)
    if n == 0:
        body = f"{key} = {value}\n{body}"
    return text[:start] + body + text[end:]


def derived_profile(robot: str, address: tuple[str, int], out: Path) -> Path:
    """The shipped profile aimed at the stand-in, its Zenoh config file made absolute."""
    from handover.daemon.profile import profile_path

    shipped = profile_path(ROBOTS[robot].profile)
    text = shipped.read_text(encoding="utf-8")
    section = "fanuc" if robot == "fanuc" else "kortex"
    text = set_key(text, section, "address", json.dumps(address[0]))
    text = set_key(text, section, "port", str(address[1]))
    if robot == "kinova":
        text = set_key(text, "kortex", "backend", '"fake-remote"')
    # A simulated robot on a desktop: the rt loop keeps the shipped SCHED_FIFO priority
    # where the user may have it (the daemon runs with --allow-non-rt: refused, it runs at
    # normal priority and says so), unpinned and with memory not locked: pinned to one of
    # two cores it would crowd out the stand-in, the planner and the person. At normal
    # priority the planner's f() solves and the perception process pre-empted the 1 kHz
    # loop for up to 29 ms, and the emulated controller stopped on a buffer underflow.
    text = set_key(text, "rt", "lock_memory", "false")
    text = re.sub(r"^cpu\s*=.*$", "# cpu: not pinned for the demo", text, count=1, flags=re.M)
    config = re.search(r'^config_file\s*=\s*"([^"]*)"', text, flags=re.M)
    if config and config.group(1):
        text = set_key(text, "zenoh", "config_file",
                        json.dumps(str((shipped.parent / config.group(1)).resolve())))
    path = out / f"{ROBOTS[robot].profile}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def home_of(robot_id: str) -> np.ndarray:
    """Where the planner's cycle starts and ends: [task] home, [robot] home or its default."""
    from handover.daemon.profile import load_profile
    from handover.task.planner import default_home

    profile = load_profile(robot_id)
    return np.asarray(profile.task.home or profile.robot.home or default_home(robot_id),
                      dtype=float)


# ----------------------------------------------------------------------------- the system
class System:
    """The processes of one run of ``robot``, logs and reports in ``out``."""

    def __init__(self, robot: str, out: Path) -> None:
        self.robot = robot
        self.out = Path(out)
        self.children: list[Child] = []
        self.session = None
        self.closers: list[Callable[[], None]] = []
        self.report_path = self.out / "emulator-report.json"

    def start(self, name: str, args: list[str], **kw) -> Child:
        """Start ``handover <args>`` as ``name``. A Ctrl-C between the fork and the
        bookkeeping would leave a child that ``stop_all`` does not know; the signal is
        deferred until it is listed, and acted on (as KeyboardInterrupt) right after."""
        with _signals_deferred():
            child = Child(name, args, self.out, **kw)
            self.children.append(child)
        return child

    # -- bring-up ----------------------------------------------------------------------
    def start_robot(self, home) -> tuple[str, int]:
        """The stand-in, its arm at ``home`` (rad, URDF) as the planner expects at start."""
        if self.robot == "fanuc":
            from handover.daemon.profile import profile_path
            from handover.models.fanuc_coupling import urdf_to_fanuc
            ready = self.out / "emulator.ready"
            ready.unlink(missing_ok=True)
            joints = ",".join(f"{v:.6f}" for v in np.degrees(urdf_to_fanuc(np.asarray(home))))
            self.start("emulator", [
                "sim-robot", "fanuc", "--address", "127.0.0.1:0", "--ready-file", str(ready),
                "--report", str(self.report_path), "--initial-joints-deg", joints,
                "--profile", str(profile_path(ROBOTS["fanuc"].profile))])
            wait_until(lambda: ready.exists(), 30, "the FANUC emulator", self.children)
            host, port = ready.read_text().strip().rsplit(":", 1)
            return host, int(port)
        child = self.start("fake-gen3", ["sim-robot", "kinova", "--port", "0", "--q0-deg",
                                         *(f"{v:.6f}" for v in np.degrees(home))],
                           pipe_stdout=True)
        line = child.read_line(30.0)
        match = re.search(r"listening on ([\d.]+):(\d+)", line)
        if match is None:
            raise CommunicationError(f"the fake Gen3 did not start: {line!r}\n{child.tail()}")
        return match.group(1), int(match.group(2))

    def start_daemon(self, profile: Path, endpoint: str, port: int) -> None:
        daemon = self.start("daemon", ["daemon", "--profile", str(profile), "--allow-non-rt",
                                       "--zenoh-listen", endpoint, "--ready-timeout", "40"])
        wait_until(lambda: _port_open(port), 60, "the daemon's Zenoh endpoint", [daemon])

    def open_session(self, endpoint: str):
        """This process's own Zenoh session to the daemon at ``endpoint``."""
        from handover.clients.connection import Connection, open_client_session
        self.session = open_client_session(Connection(connect=(endpoint,)))
        return self.session

    def wait_alive(self, robot_name: str, process: str, timeout_s: float) -> None:
        from handover.proto.keys import RobotKeys
        key = RobotKeys(robot_name).alive(process)

        def alive() -> bool:
            return any(r.ok is not None
                       for r in self.session.liveliness().get(key, timeout=0.5))
        wait_until(alive, timeout_s, f"the {process} ('{key}')", self.children)

    def pid(self, name: str) -> int | None:
        """The process id of the child ``name`` while it runs, else None."""
        child = next((c for c in self.children if c.name == name), None)
        return child.proc.pid if child is not None and child.alive() else None

    # -- shutdown ------------------------------------------------------------------------
    def stop_all(self) -> dict[str, int]:
        """Stop every child, last started first (the daemon brings the robot to rest)."""
        codes = {}
        budgets = {"daemon": 20.0, "emulator": 10.0}
        for child in reversed(self.children):
            if child.name == "daemon" and self.session is not None:
                self.close_zenoh()
            codes[child.name] = child.stop(budgets.get(child.name, 5.0))
        self.close_zenoh()
        return codes

    def close_zenoh(self) -> None:
        """Run the ``closers`` (subscribers, a recorder: once each), then close the
        session, before the daemon goes (a session to a stopped router hangs on close)."""
        while self.closers:
            self.closers.pop()()
        if self.session is not None and not self.session.is_closed():
            self.session.close()
