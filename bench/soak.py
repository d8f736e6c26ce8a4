"""``handover bench soak``: the FANUC system doing handover after handover for minutes, watched.

Real processes, as deployed on one host and as ``handover demo`` runs them (the same
bring-up, ``handover.clients.system``): ``handover sim-robot fanuc`` (the Stream Motion
emulator), ``handover daemon`` (with its rt process), ``handover planner`` and
``handover perception --source sim``, a person who asks for the drill, takes it, hands it
back and asks again: the shipped FANUC scenario with its handover block repeated
(``_soak_scenario``). This process watches over Zenoh.

``--mode goals`` is the older, narrower run: no planner, a person standing 1.2 m in front
of the robot, and this process sending joint goal A, waiting for arrival, then goal B,
and so on.

Reported, for the whole run:

- ``handovers`` (handovers mode): cycles completed and failed, each failure with its
  outcome (the planner's reason, or the person's "gave up"), cycle durations (median,
  max) and what ended the run (``_soak_cycles``);
- ``cycles`` (goals mode): goals reached, and goals that did not arrive in time;
- ``missed_status_replies``: the rt loop's count of statuses it answered late (catch-up
  commands), and the controller's own view: interpolated cycles, underflows, statuses
  never answered;
- ``alarms``: the controller's alarm log, and ALARM / FAULT / RT_LOOP_LOST events;
- ``memory``: resident set size (RSS) of the daemon, of the rt process and of the
  planner, sampled every ``--sample-s``; first, last, maximum and the least-squares
  growth rate after the first sample (kB per minute);
- ``wake_latency``: the rt loop's own wake-latency figures (p50, p99, max since start) at
  each sample and at the end;
- ``distance``: the smallest robot-human distance published, how many published states
  were closer than the profile's safety margin, both also outside contact mode (in
  contact mode the tool may touch the receiving hand), protective stops.

The run lasts ``--minutes`` (the cycle running at the end is waited for) or exactly
``--handovers N`` cycles. It ends early when the planner aborts (it then waits for a
reset), when a cycle does not end within ``--cycle-timeout-s`` (the person is then out of
step), or when a process exits. Not part of CI (a short smoke run is).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from handover.bench._soak_cycles import CycleLog, PersonLog
from handover.bench._soak_scenario import HandoverTimeline, repeated_handovers
from handover.clients.system import (ROBOTS, System, default_scenario, derived_profile,
                                     free_tcp_port, home_of)
from handover.task.scenario import load_scenario

__all__ = ["run"]

_ROBOT = "fanuc"
_GOALS = ((0.3, 0.2, -0.1, 0.2, -0.6, 0.4), (-0.3, 0.1, 0.1, -0.2, -0.4, -0.4))
_ARRIVAL_TOLERANCE_RAD = 0.02
_PROGRESS_EVERY_S = 15.0
# The person's wait for the robot to go home before asking again (_soak_scenario).
_REST_BETWEEN_HANDOVERS_S = 20.0
_STANDING_PERSON = """name = "soak"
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
    p.add_argument("--mode", choices=("handovers", "goals"), default="handovers",
                   help="handovers through the planner (default), or joint goals A <-> B")
    p.add_argument("--minutes", type=float, default=1.0, help="how long to run (default 1)")
    p.add_argument("--seconds", type=float, default=None,
                   help="run length in seconds instead (smoke tests)")
    p.add_argument("--handovers", type=int, default=None, metavar="N",
                   help="run exactly N handover cycles instead of a time")
    p.add_argument("--sample-s", type=float, default=5.0,
                   help="memory and timing sample interval (default 5 s)")
    p.add_argument("--arrival-timeout-s", type=float, default=15.0,
                   help="goals mode: a goal not reached within this counts as missed")
    p.add_argument("--cycle-timeout-s", type=float, default=120.0,
                   help="handovers mode: a cycle not ended within this fails and ends the run")
    # `handover bench soak --json` hands its --json on with the options: accept it here.
    p.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    return p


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


class _Observer:
    """What the state and event streams said (Zenoh callback threads)."""

    def __init__(self, client, margin_m: float) -> None:
        self.lock = threading.Lock()
        self.last = None
        self.margin_m = margin_m
        self.min_distance = math.inf
        self.below_margin = 0
        self.min_outside_contact = math.inf
        self.below_margin_outside_contact = 0
        self.events: dict[str, int] = {}
        self.bad_events: list[str] = []
        self._subs = [client.on_state(self._state), client.on_event(self._event)]

    def _state(self, state) -> None:
        with self.lock:
            self.last = state
            if state.min_distance is not None:
                self.min_distance = min(self.min_distance, state.min_distance)
                self.below_margin += state.min_distance < self.margin_m
                if not state.contact:   # contact mode lets the tool reach the receiving hand
                    self.min_outside_contact = min(self.min_outside_contact, state.min_distance)
                    self.below_margin_outside_contact += state.min_distance < self.margin_m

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


@dataclass
class _Soak:
    """One run's system and watchers, as the loops of both modes use them."""

    system: System
    client: object
    observer: _Observer
    rt_pid: int | None
    t0: float
    sample_s: float
    progress: TextIO | None

    def __post_init__(self) -> None:
        self.samples = [self.sample()]
        self._next_sample = self.t0 + self.sample_s

    def sample(self) -> dict:
        stats = self.observer.last.stats if self.observer.last is not None else None
        pid = self.system.pid
        return {"t_s": round(time.monotonic() - self.t0, 2),
                "daemon_rss_kb": _rss_kb(pid("daemon")), "rt_rss_kb": _rss_kb(self.rt_pid),
                "planner_rss_kb": _rss_kb(pid("planner")),
                "wake_p99_us": stats.wake_p99_us if stats else None,
                "wake_max_us": stats.wake_max_us if stats else None}

    def sample_if_due(self) -> None:
        if time.monotonic() >= self._next_sample:
            self.samples.append(self.sample())
            self._next_sample += self.sample_s

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        if self.progress is not None:
            print(f"soak: {self.elapsed():.0f} s, {text}", file=self.progress, flush=True)


def _memory(samples: list[dict], key: str) -> dict:
    series = [(s["t_s"], s[key]) for s in samples if s[key] is not None]
    values = [kb for _, kb in series]
    return {"first_kb": values[0] if values else None, "last_kb": values[-1] if values else None,
            "max_kb": max(values) if values else None,
            "growth_kb_per_min": _growth_kb_per_min(series)}


def _cycle_goals(soak: _Soak, seconds: float, timeout_s: float) -> dict:
    """Goal A, arrival, goal B, arrival, ... for ``seconds``; counts."""
    from handover.clients import RequestRejected

    ended_by = "time"
    reached = missed = index = 0
    while soak.elapsed() < seconds:
        goal = _GOALS[index % 2]
        index += 1
        try:
            goal_id = soak.client.move(goal, speed_scale=1.0).goal_id
        except RequestRejected as exc:
            ended_by = f"goal refused: {exc}"
            break
        deadline = time.monotonic() + timeout_s
        while not soak.observer.arrived(goal_id, goal) and time.monotonic() < deadline:
            time.sleep(0.02)
            soak.sample_if_due()
        if soak.observer.arrived(goal_id, goal):
            reached += 1
        else:
            missed += 1
        if index % 10 == 0:
            soak.say(f"{reached} goals reached, {missed} missed")
    return {"seconds": round(soak.elapsed(), 1), "reached": reached, "missed": missed,
            "ended_by": ended_by}


def _cycle_handovers(soak: _Soak, cycles: CycleLog, person: PersonLog, *,
                     seconds: float | None, count: int | None, timeout_s: float) -> dict:
    """Watch handover after handover until the time (or ``count``) is done; the figures."""
    seen, last_say = 0, soak.t0
    while True:
        for verdict in person.gave_up():
            cycles.person_gave_up(verdict)
        ended = cycles.ended()
        if len(ended) > seen:
            seen = len(ended)
            soak.say(f"{_tally(ended)} (last: {_describe(ended[-1])})")
        ended_by = _end_of_run(soak, cycles, seen, seconds=seconds, count=count,
                               timeout_s=timeout_s)
        if ended_by is not None:
            break
        if time.monotonic() - last_say >= _PROGRESS_EVERY_S:
            last_say = time.monotonic()
            soak.say(f"{_tally(cycles.ended())}, phase {cycles.phase}")
        soak.sample_if_due()
        time.sleep(0.05)
    return _handover_figures(cycles.ended(), ended_by, soak.elapsed())


def _describe(cycle) -> str:
    if cycle.duration_s is None:
        return cycle.outcome
    return f"{cycle.outcome}, {cycle.duration_s:.1f} s"


def _end_of_run(soak: _Soak, cycles: CycleLog, seen: int, *, seconds: float | None,
                count: int | None, timeout_s: float) -> str | None:
    """Why the run ends now, or None to go on."""
    if cycles.aborted:
        return "the planner aborted"
    if count is not None and seen >= count:
        return f"{count} handovers"
    running = cycles.running_since()
    if count is None and running is None and soak.elapsed() >= seconds:
        return "time"
    now = time.monotonic()
    if running is not None and now - running > timeout_s:
        cycles.end_running(f"failed: not ended within {timeout_s:.0f} s (phase {cycles.phase})")
        return f"a cycle did not end within {timeout_s:.0f} s"
    if running is None and now - max(_last_end(cycles, soak), soak.t0) > timeout_s:
        return f"no handover started within {timeout_s:.0f} s"
    for child in soak.system.children:
        if not child.alive():
            return f"{child.name} exited with {child.proc.returncode}"
    return None


def _last_end(cycles: CycleLog, soak: _Soak) -> float:
    ended = cycles.ended()
    return soak.t0 + (ended[-1].started_s + (ended[-1].duration_s or 0.0) if ended else 0.0)


def _tally(ended: list) -> str:
    done = sum(c.completed for c in ended)
    return f"{done} handovers completed, {len(ended) - done} failed"


def _handover_figures(ended: list, ended_by: str, elapsed_s: float) -> dict:
    done = [c.duration_s for c in ended if c.completed]
    return {"completed": len(done), "failed": len(ended) - len(done),
            "failures": [{"cycle": i + 1, "outcome": c.outcome, "started_s": c.started_s,
                          "duration_s": c.duration_s}
                         for i, c in enumerate(ended) if not c.completed],
            "duration_s": {"median": statistics.median(done) if done else None,
                           "max": max(done) if done else None,
                           "all": [c.duration_s for c in ended if c.duration_s is not None]},
            "ended_by": ended_by, "seconds": round(elapsed_s, 1)}


# ----------------------------------------------------------------------------- bring-up
def _person_scenario(args: argparse.Namespace, seconds: float, out: Path) -> Path:
    """The person's scenario: handovers enough for the run, or standing still (goals)."""
    path = out / "person.toml"
    if args.mode == "goals":
        path.write_text(_STANDING_PERSON.format(seconds=seconds + 120))
        return path
    source = default_scenario(_ROBOT)
    count = args.handovers
    if count is None:
        block_s = HandoverTimeline(load_scenario(source), _REST_BETWEEN_HANDOVERS_S).block_s()
        count = math.ceil(seconds / block_s) + 1
    path.write_text(repeated_handovers(source, count, _REST_BETWEEN_HANDOVERS_S),
                    encoding="utf-8")
    return path


def _bring_up(system: System, args: argparse.Namespace) -> tuple[str, str, float]:
    """Emulator, daemon and (handovers mode) planner up; endpoint, robot name, margin."""
    from handover.daemon.profile import load_profile

    robot_id = ROBOTS[_ROBOT].profile
    address = system.start_robot(home_of(robot_id))
    profile = derived_profile(_ROBOT, address, system.out)
    loaded = load_profile(profile)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    system.start_daemon(profile, endpoint, port)
    system.open_session(endpoint)
    name = loaded.robot.key_name
    system.wait_alive(name, "daemon", 30)
    if args.mode == "handovers":
        system.start("planner", ["planner", "--profile", str(profile), "--connect", endpoint])
        system.wait_alive(name, "planner", 60)
    return endpoint, name, loaded.safety.margin_m


def _start_person(system: System, args: argparse.Namespace, seconds: float, endpoint: str,
                  name: str) -> PersonLog:
    scenario = _person_scenario(args, seconds, system.out)
    react = ["--no-react"] if args.mode == "goals" else []
    person = system.start("perception", ["perception", "--source", "sim", "--scenario",
                                         str(scenario), "--robot", name, *react,
                                         "--connect", endpoint])
    return PersonLog(person.log_path)


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    """Bench entry point (see the module docstring); returns the figures."""
    args = _parser().parse_args(argv)
    if args.json:
        progress = None
    seconds = args.seconds if args.seconds is not None else args.minutes * 60.0
    if not (math.isfinite(seconds) and seconds > 0):
        raise SystemExit(f"handover bench soak: run length {seconds} s must be > 0")
    if args.handovers is not None and (args.handovers < 1 or args.mode != "handovers"):
        raise SystemExit("handover bench soak: --handovers N needs N >= 1 and --mode handovers")
    with tempfile.TemporaryDirectory(prefix="handover-soak-") as tmp:
        system = System(_ROBOT, Path(tmp))
        try:
            figures = _run_system(system, args, seconds, progress)
        finally:
            system.stop_all()
        report = _emulator_report(system)
    return _figures(figures, report)


def _run_system(system: System, args: argparse.Namespace, seconds: float,
                progress: TextIO | None) -> dict:
    from handover.clients import HandoverClient

    endpoint, name, margin = _bring_up(system, args)
    client = HandoverClient(name, session=system.session, timeout_s=5.0)
    system.closers.append(client.close)
    observer = _Observer(client, margin)
    system.closers.append(observer.close)
    cycles = CycleLog(time.monotonic()) if args.mode == "handovers" else None
    if cycles is not None:
        cycles.follow(system.session, name)
        system.closers.append(cycles.close)
    person = _start_person(system, args, seconds, endpoint, name)
    rt_pid = client.status().rt_pid
    soak = _Soak(system, client, observer, rt_pid, time.monotonic(), args.sample_s, progress)
    soak.say(f"{args.mode} for {_length(args, seconds)} (daemon {system.pid('daemon')}, "
             f"rt {rt_pid}, planner {system.pid('planner')})")
    if cycles is None:
        goals, handovers = _cycle_goals(soak, seconds, args.arrival_timeout_s), None
    else:
        goals = None
        cycles.t0 = soak.t0
        handovers = _cycle_handovers(soak, cycles, person, seconds=seconds,
                                     count=args.handovers, timeout_s=args.cycle_timeout_s)
    soak.samples.append(soak.sample())
    return {"mode": args.mode, "goals": goals, "handovers": handovers, "soak": soak,
            "final": client.status().state}


def _length(args: argparse.Namespace, seconds: float) -> str:
    return f"{args.handovers} handovers" if args.handovers else f"{seconds:.0f} s"


def _emulator_report(system: System) -> dict | None:
    """The emulator's --report (counters, alarm log), written when it stopped."""
    try:
        return json.loads(system.report_path.read_text())
    except (OSError, ValueError):
        return None


def _figures(run: dict, report: dict | None) -> dict:
    counters = report["counters"] if report else {}
    soak, final = run["soak"], run["final"]
    observer, samples = soak.observer, soak.samples
    memory = {"daemon": _memory(samples, "daemon_rss_kb"), "rt": _memory(samples, "rt_rss_kb")}
    if run["mode"] == "handovers":
        memory["planner"] = _memory(samples, "planner_rss_kb")
    return {
        "mode": run["mode"],
        "handovers": run["handovers"] or {"run": 0, "why": "--mode goals"},
        "cycles": run["goals"],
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
        "memory": memory,
        "wake_latency": {"final_p50_us": final.stats.wake_p50_us,
                         "final_p99_us": final.stats.wake_p99_us,
                         "final_max_us": final.stats.wake_max_us,
                         "p99_us_by_sample": [s["wake_p99_us"] for s in samples]},
        "distance": {"min_m": observer.min_distance, "margin_m": observer.margin_m,
                     "states_below_margin": observer.below_margin,
                     "min_outside_contact_m": observer.min_outside_contact,
                     "states_below_margin_outside_contact":
                         observer.below_margin_outside_contact,
                     "protective_stops": observer.events.get("protective_stop", 0)},
        "reply_latency": report.get("reply_latency") if report else None,
        "samples": samples,
    }
