"""``handover bench soak``: the FANUC system running motion cycles for minutes, watched.

Real processes, as deployed on one host: ``handover sim-robot fanuc`` (the controller),
``handover daemon`` (with its rt process), ``handover perception --source sim`` (a person
standing 1.2 m in front of the robot, with the sensor's noise), and this process as the
client over Zenoh, sending goal A, waiting for arrival, then goal B, and so on.

Reported, for the whole run:

- ``cycles``: goals reached, and goals that did not arrive in time;
- ``missed_status_replies``: the rt loop's count of statuses it answered late (catch-up
  commands), and the controller's own view: interpolated cycles, underflows, statuses
  never answered;
- ``alarms``: the controller's alarm log, and ALARM / FAULT / RT_LOOP_LOST events;
- ``memory``: resident set size (RSS) of the daemon and of the rt process, sampled every
  ``--sample-s``; first, last, maximum and the least-squares growth rate after the first
  sample (kB per minute);
- ``wake_latency``: the rt loop's own wake-latency figures (p50, p99, max since start) at
  each sample and at the end;
- ``distance``: the smallest robot-human distance published, how many published states
  were closer than the profile's safety margin, protective stops.

A goal the daemon refuses (the robot faulted, e.g. on a controller alarm) ends the
cycling; ``cycles.ended_by`` says why.

Handovers through the planner are not cycled yet: the repository has no ``handover
planner`` command; when it exists, the same loop can call ``HandoverClient.handover``.
Not part of CI (a short smoke run is); the default is one minute.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TextIO

__all__ = ["run"]

_CONFIG = Path(__file__).resolve().parents[1] / "deploy" / "config"
_ROBOT = "fanuc"
_GOALS = ((0.3, 0.2, -0.1, 0.2, -0.6, 0.4), (-0.3, 0.1, 0.1, -0.2, -0.4, -0.4))
_ARRIVAL_TOLERANCE_RAD = 0.02
_PERSON = """name = "soak"
robot = "fanuc_lrmate200id7l"
sensor = "kinect_v2"
lighting = "bright"
seed = 9

[person]
position = [1.2, 0.0]
facing = [0.0, 0.0]
height_m = 1.75

[[timeline]]
action = "stand"
duration_s = {seconds:.0f}
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bench soak")
    p.add_argument("--minutes", type=float, default=1.0, help="how long to cycle (default 1)")
    p.add_argument("--seconds", type=float, default=None,
                   help="run length in seconds instead (smoke tests)")
    p.add_argument("--sample-s", type=float, default=5.0,
                   help="memory and timing sample interval (default 5 s)")
    p.add_argument("--arrival-timeout-s", type=float, default=15.0,
                   help="a goal not reached within this counts as missed")
    # `handover bench soak --json` hands its --json on with the options: accept it here.
    p.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    return p


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kb(pid: int | None) -> int | None:
    """Resident set size of ``pid`` in kB (None once it is gone)."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def _growth_kb_per_min(samples: list[tuple[float, int]]) -> float | None:
    """Least-squares slope of RSS over time, leaving out the first (warm-up) sample."""
    pts = [(t, kb) for t, kb in samples[1:] if kb is not None]
    if len(pts) < 2:
        return None
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mk = sum(k for _, k in pts) / n
    var = sum((t - mt) ** 2 for t, _ in pts)
    if var == 0:
        return None
    return 60.0 * sum((t - mt) * (k - mk) for t, k in pts) / var


class _System:
    """The emulator, the daemon and the simulated person, each its own process."""

    def __init__(self, tmp: Path, seconds: float) -> None:
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, object] = {}
        ready, self.report_path = tmp / "emulator.addr", tmp / "emulator.json"
        self._start("emulator", "sim-robot", "fanuc", "--address", "127.0.0.1:0",
                    "--ready-file", str(ready), "--report", str(self.report_path),
                    "--initial-joints-deg", "0,0,0,0,-90,0")
        deadline = time.monotonic() + 30
        while not ready.exists():
            if self.procs["emulator"].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the FANUC emulator did not start")
            time.sleep(0.05)
        host, port = ready.read_text().strip().rsplit(":", 1)
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        profile = self._profile(host, int(port))
        from handover.daemon.profile import load_profile
        self.margin_m = load_profile(profile).safety.margin_m
        self._start("daemon", "daemon", "--profile", str(profile), "--allow-non-rt",
                    "--zenoh-listen", self.endpoint, "--ready-timeout", "30")
        scenario = tmp / "person.toml"
        scenario.write_text(_PERSON.format(seconds=seconds + 120))
        self.person_args = ("perception", "--source", "sim", "--scenario", str(scenario),
                            "--robot", _ROBOT, "--no-react", "--connect", self.endpoint)

    def _profile(self, host: str, port: int) -> Path:
        """The shipped FANUC profile pointed at the emulator, without locked memory (an
        mlockall of the whole interpreter outlasts the controller's buffer on a small
        machine) and without its Zenoh file (endpoints come from the command line)."""
        text = (_CONFIG / "fanuc_lrmate200id7l.toml").read_text()
        for pattern, new in ((r'^address = "[^"]*"', f'address = "{host}"'),
                             (r"^port = \d+", f"port = {port}"),
                             (r"^lock_memory = true", "lock_memory = false"),
                             (r'^config_file = "[^"]*"', 'config_file = ""')):
            text, n = re.subn(pattern, new, text, count=1, flags=re.M)
            if n != 1:
                raise RuntimeError(f"{pattern!r} not found in the shipped FANUC profile")
        path = self.tmp / "fanuc.toml"
        path.write_text(text)
        return path

    def _start(self, name: str, *args: str) -> None:
        log = (self.tmp / f"{name}.log").open("w")
        self.logs[name] = log
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "handover.clients.cli.main", *args],
            stdout=log, stderr=subprocess.STDOUT)

    def start_person(self) -> None:
        self._start("person", *self.person_args)

    def pid(self, name: str) -> int | None:
        proc = self.procs.get(name)
        return proc.pid if proc is not None and proc.poll() is None else None

    def stop(self) -> dict | None:
        """SIGTERM in order (person, daemon, emulator); the emulator's report."""
        for name in ("person", "daemon", "emulator"):
            proc = self.procs.get(name)
            if proc is None or proc.poll() is not None:
                continue
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for log in self.logs.values():
            log.close()
        if self.report_path.exists():
            return json.loads(self.report_path.read_text())
        return None


def _connect(endpoint: str, deadline_s: float):
    """A client of the daemon once it is up (its liveliness token visible)."""
    from handover.clients import Connection, HandoverClient
    from handover.errors import CommunicationError

    deadline = time.monotonic() + deadline_s
    while True:
        try:
            client = HandoverClient(_ROBOT, Connection(connect=(endpoint,)), timeout_s=5.0)
        except CommunicationError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
            continue
        while time.monotonic() < deadline:
            if client.is_alive("daemon"):
                return client
            time.sleep(0.2)
        client.close()
        raise RuntimeError(f"the daemon at {endpoint} did not come up in {deadline_s:g} s")


class _Observer:
    """What the state and event streams said (Zenoh callback threads)."""

    def __init__(self, client, margin_m: float) -> None:
        self.lock = threading.Lock()
        self.last = None
        self.margin_m = margin_m
        self.min_distance = math.inf
        self.below_margin = 0
        self.events: dict[str, int] = {}
        self.bad_events: list[str] = []
        self._subs = [client.on_state(self._state), client.on_event(self._event)]

    def _state(self, state) -> None:
        with self.lock:
            self.last = state
            if state.min_distance is not None:
                self.min_distance = min(self.min_distance, state.min_distance)
                self.below_margin += state.min_distance < self.margin_m

    def _event(self, event) -> None:
        with self.lock:
            self.events[event.kind.value] = self.events.get(event.kind.value, 0) + 1
            if event.kind.value in ("alarm", "fault", "rt_loop_lost"):
                self.bad_events.append(f"{event.kind.value}: {event.text}")

    def arrived(self, goal_id: int, goal) -> bool:
        s = self.last
        return (s is not None and s.goal_id == goal_id
                and max(abs(a - b) for a, b in zip(s.q, goal)) < _ARRIVAL_TOLERANCE_RAD)

    def close(self) -> None:
        for sub in self._subs:
            sub.close()


def _sample(system: _System, rt_pid: int | None, observer: _Observer, t0: float) -> dict:
    state = observer.last
    stats = state.stats if state is not None else None
    return {"t_s": round(time.monotonic() - t0, 2),
            "daemon_rss_kb": _rss_kb(system.pid("daemon")), "rt_rss_kb": _rss_kb(rt_pid),
            "wake_p99_us": stats.wake_p99_us if stats else None,
            "wake_max_us": stats.wake_max_us if stats else None}


def _memory(samples: list[dict], key: str) -> dict:
    series = [(s["t_s"], s[key]) for s in samples if s[key] is not None]
    values = [kb for _, kb in series]
    return {"first_kb": values[0] if values else None, "last_kb": values[-1] if values else None,
            "max_kb": max(values) if values else None,
            "growth_kb_per_min": _growth_kb_per_min(series)}


def _cycle(client, observer: _Observer, seconds: float, sample_s: float, timeout_s: float,
           system: _System, rt_pid: int | None, progress: TextIO | None) -> dict:
    """Goal A, arrival, goal B, arrival, ... for ``seconds``; counts and samples."""
    from handover.clients import RequestRejected

    t0 = time.monotonic()
    ended_by = "time"
    reached = missed = 0
    samples = [_sample(system, rt_pid, observer, t0)]
    next_sample = t0 + sample_s
    index = 0
    while time.monotonic() - t0 < seconds:
        goal = _GOALS[index % 2]
        index += 1
        try:
            goal_id = client.move(goal, speed_scale=1.0).goal_id
        except RequestRejected as exc:
            ended_by = f"goal refused: {exc}"
            break
        deadline = time.monotonic() + timeout_s
        while not observer.arrived(goal_id, goal) and time.monotonic() < deadline:
            time.sleep(0.02)
            if time.monotonic() >= next_sample:
                samples.append(_sample(system, rt_pid, observer, t0))
                next_sample += sample_s
        if observer.arrived(goal_id, goal):
            reached += 1
        else:
            missed += 1
        if progress and index % 10 == 0:
            print(f"soak: {time.monotonic() - t0:.0f} s, {reached} goals reached, "
                  f"{missed} missed", file=progress)
    samples.append(_sample(system, rt_pid, observer, t0))
    return {"seconds": round(time.monotonic() - t0, 1), "reached": reached, "missed": missed,
            "ended_by": ended_by, "samples": samples}


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    """Bench entry point (see the module docstring); returns the figures."""
    args = _parser().parse_args(argv)
    if args.json:
        progress = None
    seconds = args.seconds if args.seconds is not None else args.minutes * 60.0
    if not (math.isfinite(seconds) and seconds > 0):
        raise SystemExit(f"handover bench soak: run length {seconds} s must be > 0")
    with tempfile.TemporaryDirectory(prefix="handover-soak-") as tmp:
        system = _System(Path(tmp), seconds)
        client = observer = None
        report = None
        try:
            client = _connect(system.endpoint, 60.0)
            system.start_person()
            observer = _Observer(client, system.margin_m)
            rt_pid = client.status().rt_pid
            if progress:
                print(f"soak: cycling A <-> B for {seconds:.0f} s (daemon "
                      f"{system.pid('daemon')}, rt {rt_pid})", file=progress)
            cycles = _cycle(client, observer, seconds, args.sample_s,
                            args.arrival_timeout_s, system, rt_pid, progress)
            final = client.status().state
        finally:
            if observer is not None:
                observer.close()
            if client is not None:
                client.close()
            report = system.stop()
    return _figures(cycles, final, observer, report)


def _figures(cycles: dict, final, observer: _Observer, report: dict | None) -> dict:
    counters = report["counters"] if report else {}
    samples = cycles.pop("samples")
    return {
        "cycles": cycles,
        "handovers": {"run": 0, "why": "no `handover planner` command in this build"},
        "missed_status_replies": {
            "rt_late_replies": final.counters.missed_replies,
            "rt_overruns": final.counters.overruns,
            "controller_interpolated": counters.get("missed"),
            "controller_underflows": counters.get("underflows"),
            "controller_unanswered": counters.get("unanswered_statuses"),
            "statuses_sent": counters.get("statuses_sent"),
        },
        "alarms": {"controller": [a["code"] for a in report["alarms"]] if report else None,
                   "events": observer.bad_events},
        "memory": {"daemon": _memory(samples, "daemon_rss_kb"),
                   "rt": _memory(samples, "rt_rss_kb")},
        "wake_latency": {"final_p50_us": final.stats.wake_p50_us,
                         "final_p99_us": final.stats.wake_p99_us,
                         "final_max_us": final.stats.wake_max_us,
                         "p99_us_by_sample": [s["wake_p99_us"] for s in samples]},
        "distance": {"min_m": observer.min_distance, "margin_m": observer.margin_m,
                     "states_below_margin": observer.below_margin,
                     "protective_stops": observer.events.get("protective_stop", 0)},
        "reply_latency": report.get("reply_latency") if report else None,
        "samples": samples,
    }
