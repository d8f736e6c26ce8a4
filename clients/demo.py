"""``handover demo``: one complete handover on a robot stand-in, recorded, summarised, plotted.

The product's main job in one command. Every part is the real process a lab runs, on
loopback Zenoh with explicit endpoints:

    handover sim-robot fanuc|kinova        the robot (FANUC emulator over UDP, fake Gen3 over TCP)
    handover daemon --allow-non-rt         rt loop + RPC + telemetry, listening on a free port
    handover planner                       the handover state machine, g() and f()
    handover perception --source sim       the scenario's person, seen through a noisy sensor

The demo writes a profile derived from the shipped one (the stand-in's address and port,
for Kinova the ``fake-remote`` backend) and, when ``--lighting`` / ``--sensor`` are given, a
derived scenario, both into the output directory. It waits for each process to be ready
(the stand-in's address, the daemon's and the planner's liveliness tokens), records every
message of the robot with ``LiveRecorder`` while the person plays the scenario, and ends
when the planner's state machine is back in IDLE with a completed cycle, when the
handover cannot complete any more (aborted, a process died, the person's timeline ended),
or at the deadline. Bring-up and shutdown are ``handover.clients.system``'s (shared with
``handover bench soak``): on every way out the processes are stopped in the reverse order
of their start.

Outputs in ``--out``: ``summary.json``, ``demo.mcap``, ``profile.png``, ``capsules.png``,
the derived inputs and one log per process.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from handover.clients.system import (ROBOTS, Child, System, default_scenario,
                                     derived_profile, free_tcp_port, home_of, set_key,
                                     signals_ignored)
from handover.errors import HandoverError, ValidationError

__all__ = ["DemoOptions", "DemoResult", "run_demo", "ROBOTS", "default_scenario"]

_STATUS_EVERY_S = 0.25
# A sample of the state stream holds until the next one, at most this long (a gap in the
# samples is not counted as time below the margin or in contact mode).
_SAMPLE_HOLD_S = 0.1


@dataclass(frozen=True)
class DemoOptions:
    robot: str | None = None          # fanuc | kinova; None: the scenario's robot, else fanuc
    scenario: Path | None = None
    lighting: str | None = None       # bright | dark: overrides the scenario's
    sensor: str | None = None         # kinect_v2 | realsense_openpose: overrides the scenario's
    out: Path = Path("handover-demo")
    timeout_s: float = 100.0

    def validate(self) -> DemoOptions:
        """The options checked, ``robot`` filled in (from the scenario when not given)."""
        if self.scenario is not None and not Path(self.scenario).is_file():
            raise ValidationError(f"--scenario {self.scenario}: no such file", field="scenario",
                                  value=str(self.scenario))
        if self.robot is None:
            return replace(self, robot=self._scenario_robot()).validate()
        if self.robot not in ROBOTS:
            raise ValidationError(f"--robot {self.robot!r} is not one of {', '.join(ROBOTS)}",
                                  field="robot", value=self.robot, allowed=", ".join(ROBOTS))
        if not (math.isfinite(self.timeout_s) and 10.0 <= self.timeout_s <= 3600.0):
            raise ValidationError(f"--timeout {self.timeout_s} s is outside [10, 3600] s",
                                  field="timeout", value=self.timeout_s, allowed="10..3600 s")
        return self

    def _scenario_robot(self) -> str:
        """The demo robot the scenario is written for (fanuc without a scenario)."""
        if self.scenario is None:
            return "fanuc"
        from handover.task.scenario import load_scenario
        robot_id = load_scenario(self.scenario).robot
        for name, robot in ROBOTS.items():
            if robot.profile == robot_id:
                return name
        raise ValidationError(f"--scenario {self.scenario} is for {robot_id}, which the demo "
                              f"has no stand-in for", field="scenario", value=str(self.scenario),
                              allowed=", ".join(r.profile for r in ROBOTS.values()))


@dataclass
class DemoResult:
    summary: dict
    exit_code: int
    out: Path
    files: list[Path] = field(default_factory=list)


def _derived_scenario(options: DemoOptions, out: Path) -> Path:
    """The scenario to play: the given or default one, with the lighting / sensor chosen."""
    source = Path(options.scenario) if options.scenario else default_scenario(options.robot)
    if options.lighting is None and options.sensor is None:
        return source
    text = source.read_text(encoding="utf-8")
    if options.lighting is not None:
        text = set_key(text, None, "lighting", json.dumps(options.lighting))
    if options.sensor is not None:
        text = set_key(text, None, "sensor", json.dumps(options.sensor))
    path = out / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- watching
class Watch:
    """What the demo sees on Zenoh: states, phase changes, adaptations, events."""

    def __init__(self, session, robot_name: str, t0: float) -> None:
        from handover.proto import codec, task
        from handover.proto.keys import RobotKeys

        keys, task_keys = RobotKeys(robot_name), task.TaskKeys(robot_name)
        self.t0 = t0
        self.lock = threading.Lock()
        # (t, min distance, body distance, contact, tool-to-hand distance) with a human in view
        self.distances: list[tuple[float, float, float, bool, float | None]] = []
        self.last_state = None
        self.states = 0
        self.phases: list = []
        self.adaptations: list = []
        self.events: list = []
        self._subs = [
            session.declare_subscriber(keys.state, self._sink(codec.STATE.decode, self._state)),
            session.declare_subscriber(keys.events, self._sink(codec.EVENT.decode, self.events.append)),
            session.declare_subscriber(task_keys.events, self._sink(task.decode_phase, self.phases.append)),
            session.declare_subscriber(task_keys.adaptation,
                                       self._sink(task.decode_adaptation, self.adaptations.append)),
        ]

    def _sink(self, decode, take):
        def on_sample(sample) -> None:
            try:
                message = decode(sample.payload.to_bytes())
            except (HandoverError, ValueError):
                return
            with self.lock:
                take(message)
        return on_sample

    def _state(self, state) -> None:
        self.last_state = state
        self.states += 1
        if state.min_distance is not None and state.lifecycle.value == "active":
            body = state.min_distance if state.body_distance is None else state.body_distance
            self.distances.append((state.t, state.min_distance, body, state.contact,
                                   state.contact_distance))

    def close(self) -> None:
        """Undeclare the subscribers (once; the data stays for the summary)."""
        subs, self._subs = self._subs, []
        for sub in subs:
            sub.undeclare()

    # -- what it means -----------------------------------------------------------------
    @property
    def phase(self) -> str:
        with self.lock:
            return self.phases[-1].phase if self.phases else "idle"

    def outcome(self) -> str | None:
        """'completed', 'aborted', 'failed: why' once the cycle ended, else None."""
        with self.lock:
            for change in self.phases:
                if change.phase == "aborted":
                    return "aborted"
                if change.phase == "idle" and change.previous == "home":
                    return "completed" if change.cycle >= 1 else f"failed: {change.reason}"
        return None

    def d_min(self) -> float | None:
        with self.lock:
            return min((d for _, d, *_ in self.distances), default=None)


# ----------------------------------------------------------------------------- the run
class _Run(System):
    """The processes of one demo, watched and recorded while the person plays."""

    def __init__(self, options: DemoOptions, status: TextIO | None) -> None:
        super().__init__(options.robot, Path(options.out))
        self.o = options
        self.status = status
        self.watch: Watch | None = None
        self._printed_phase: str | None = None
        self.recording = None          # the run's RunRecording, once read for the summary
        self.clearance = None          # its true Clearance (record.clearance)

    def watch_robot(self, endpoint: str, robot_name: str) -> None:
        """Open the session, subscribe the ``Watch``, wait for the daemon's token."""
        self.open_session(endpoint)
        self.watch = Watch(self.session, robot_name, time.monotonic())
        self.closers.append(self.watch.close)
        self.wait_alive(robot_name, "daemon", 30)

    def record(self, recorder) -> None:
        """Close ``recorder`` first when the session closes."""
        self.closers.append(recorder.close)

    # -- the handover --------------------------------------------------------------------
    def follow(self, person: Child, deadline: float) -> str:
        """Print the status line until the cycle ends; the outcome."""
        watch, last_print = self.watch, 0.0
        while True:
            outcome = watch.outcome()
            if outcome is not None:
                return outcome
            for child in self.children:
                if child is not person and not child.alive():
                    return f"failed: {child.name} exited with {child.proc.returncode}"
            if not person.alive():
                return f"failed: the person's scenario ended in phase '{watch.phase}'"
            now = time.monotonic()
            if now > deadline:
                return f"failed: not finished within {self.o.timeout_s:.0f} s (phase '{watch.phase}')"
            if self.status is not None and now - last_print >= _STATUS_EVERY_S:
                last_print = now
                self._status_line(now)
            time.sleep(0.05)

    def _status_line(self, now: float) -> None:
        """One line, rewritten in place on a terminal; elsewhere one line per phase."""
        watch = self.watch
        state = watch.last_state
        d = state.min_distance if state is not None else None
        d_text = f"{d:6.3f} m" if d is not None else "   --   "
        d_min = watch.d_min()
        low = f"{d_min:.3f} m" if d_min is not None else "--"
        line = f"[{now - watch.t0:5.1f} s] {watch.phase:<12} d {d_text}  d_min {low}"
        if self.status.isatty():
            self.status.write(f"\r{line}  ")
        elif watch.phase != self._printed_phase:
            self._printed_phase = watch.phase
            self.status.write(line + "\n")
        self.status.flush()


def run_demo(options: DemoOptions, status: TextIO | None = None) -> DemoResult:
    """Run one demo (see the module docstring); never leaves a child process behind.
    Exit code 0: completed without a margin breach or robot alarm; 1: not; 130: interrupted."""
    options = options.validate()
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(options, status)
    t_start = time.monotonic()
    outcome, interrupted = "failed: not started", False
    try:
        outcome = _play(run, options, t_start)
    except KeyboardInterrupt:          # Ctrl-C (and SIGTERM, which the CLI maps onto it)
        outcome, interrupted = "failed: interrupted", True
    except (HandoverError, OSError) as exc:
        outcome = f"failed: {exc}"
    finally:
        with signals_ignored():
            codes = run.stop_all()
    summary = _summary(run, options, outcome, codes, time.monotonic() - t_start)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    files = [out / "summary.json"]
    if interrupted:
        return DemoResult(summary, 130, out, files)
    if run.recording is not None and run.watch is not None and run.watch.states:
        from handover.record.profile import render_figures
        files += render_figures(run.recording, out, robot_id=ROBOTS[options.robot].profile,
                                margin=summary["margin_m"], clearance=run.clearance)
        files.append(out / "demo.mcap")
    ok = summary["completed"] and not summary["margin_breached"] and not summary["robot_alarms"]
    return DemoResult(summary, 0 if ok else 1, out, files)


def _play(run: _Run, options: DemoOptions, t_start: float) -> str:
    """Bring everything up in order, play the scenario, follow it; the outcome."""
    from handover.daemon.profile import load_profile
    from handover.record.live import LiveRecorder
    from handover.task.scenario import load_scenario

    out, status = run.out, run.status
    scenario_path = _derived_scenario(options, out)
    scenario = load_scenario(scenario_path)
    robot_id = ROBOTS[options.robot].profile
    if scenario.robot != robot_id:
        raise ValidationError(f"--scenario {scenario_path} is for {scenario.robot}, "
                              f"not for --robot {options.robot} ({robot_id})",
                              field="scenario", value=str(scenario_path))
    _compile_kernels(status)
    address = run.start_robot(home_of(robot_id))
    profile_file = derived_profile(options.robot, address, out)
    name = load_profile(profile_file).robot.key_name
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    _say(status, f"{options.robot}: stand-in at {address[0]}:{address[1]}, daemon on {endpoint}")
    run.start_daemon(profile_file, endpoint, port)
    run.watch_robot(endpoint, name)
    run.start("planner", ["planner", "--profile", str(profile_file), "--connect", endpoint])
    run.wait_alive(name, "planner", 60)
    run.record(LiveRecorder(run.session, name, out / "demo.mcap",
                            metadata={"scenario": scenario.name or scenario_path.name,
                                      "robot_id": robot_id}))
    _say(status, f"playing '{scenario.name or scenario_path.name}' "
                 f"({scenario.sensor}, {scenario.lighting})")
    person = run.start("perception", ["perception", "--source", "sim", "--scenario",
                                      str(scenario_path), "--robot", name,
                                      "--connect", endpoint])
    outcome = run.follow(person, t_start + options.timeout_s)
    if status is not None and status.isatty():
        status.write("\n")
    return outcome


def _compile_kernels(status: TextIO | None) -> None:
    """The control kernels into numba's cache before any process needs them: after an
    install or an upgrade each process would compile them itself, 11-30 s, while the
    demo waits 30 s for the daemon (about 1.5 s when the cache is current)."""
    from handover.control.precompile import compile_kernels

    _say(status, "control kernels: loading or compiling (once after an install or upgrade)")
    _say(status, f"control kernels: {compile_kernels().summary()}")


def _say(status: TextIO | None, text: str) -> None:
    if status is not None:
        status.write(text + "\n")
        status.flush()


# ----------------------------------------------------------------------------- summary
def _summary(run: _Run, options: DemoOptions, outcome: str, codes: dict[str, int],
             elapsed_s: float) -> dict:
    from handover.daemon.profile import load_profile

    margin = load_profile(ROBOTS[options.robot].profile).safety.margin_m
    watch = run.watch
    person = _person_events(run)
    if outcome == "completed":
        outcome = _person_verdict(person) or outcome
    summary = {"robot": options.robot, "outcome": outcome, "completed": outcome == "completed",
               "elapsed_s": round(elapsed_s, 2), "margin_m": margin, "exit_codes": codes}
    if watch is None:
        summary.update(min_distance_m=None, time_below_margin_s=0.0,
                       min_distance_outside_contact_m=None,
                       time_below_margin_outside_contact_s=0.0, min_body_distance_m=None,
                       contact_time_s=0.0, closest_tool_to_hand_m=None,
                       perceived_margin_breached=False, true_clearance=None,
                       margin_judged_on=None, margin_breached=False,
                       phases_completed=[], adaptation=None, loop=None,
                       robot_alarms=_robot_alarms(run), events={})
        return summary
    with watch.lock:
        distances = list(watch.distances)
        changes = [(p.t, p.phase) for p in watch.phases]
        solves = [a.solve_ms for a in watch.adaptations]
        state = watch.last_state
        events = list(watch.events)
    full = [(t, d) for t, d, *_ in distances]
    outside = [(t, d) for t, d, _, contact, _ in distances if not contact]
    body = [(t, b) for t, _, b, _, _ in distances]
    tool_to_hand = [c for *_, contact, c in distances if contact and c is not None]
    perceived_breach = _margin_breached(distances, margin)
    truth = _true_clearance(run, options, margin)
    summary.update(
        min_distance_m=min((d for _, d in full), default=None),
        time_below_margin_s=round(_time_below(full, margin), 4),
        min_distance_outside_contact_m=min((d for _, d in outside), default=None),
        time_below_margin_outside_contact_s=round(_time_below(outside, margin), 4),
        min_body_distance_m=min((b for _, b in body), default=None),
        contact_time_s=round(_contact_time(distances), 4),
        closest_tool_to_hand_m=min(tool_to_hand, default=None),
        perceived_margin_breached=perceived_breach,
        true_clearance=truth,
        margin_judged_on="true person" if truth else "perceived person",
        margin_breached=truth["breached"] if truth else perceived_breach,
        phases_completed=_completed_phases([phase for _, phase in changes]),
        adaptation=_solve_stats(solves, watch.adaptations),
        loop=_loop_stats(state, watch.states),
        robot_alarms=_robot_alarms(run),
        events=_event_counts(events),
        person=person)
    return summary


def _person_events(run: _Run) -> list[dict]:
    """What the simulated person did in reaction to the robot (its JSON lines on stderr)."""
    events = []
    for child in run.children:
        if child.name != "perception":
            continue
        for line in child.log_path.read_text(errors="replace").splitlines():
            if line.startswith('{"person"'):
                try:
                    events.append(json.loads(line))
                except ValueError:
                    continue
    return events


def _true_clearance(run: _Run, options: DemoOptions, margin: float) -> dict | None:
    """The run's clearance to the simulated person's true pose, from the recording (see
    ``handover.record.clearance``); None without a recording or a true pose in it. Keeps
    the recording and the clearance on ``run`` for the figures."""
    from handover.record.clearance import true_clearance
    from handover.record.profile import load_run

    path = run.out / "demo.mcap"
    if not path.exists():
        return None
    try:
        run.recording = load_run(path)
    except HandoverError:
        return None
    run.clearance = true_clearance(run.recording, ROBOTS[options.robot].profile)
    return None if run.clearance is None else run.clearance.summary(margin)


def _person_verdict(events: list[dict]) -> str | None:
    """The planner's cycle ran through, but the person did not get the tool (or could not
    give it back): a release into a hand that never closed is a dropped tool, not a
    handover. None when the person did everything the scenario asked."""
    for event in events:
        if str(event.get("outcome", "")).startswith("gave up"):
            return f"failed: the person's {event.get('person')} {event['outcome']}"
    return None


def _time_below(distances: list[tuple[float, float]], margin: float) -> float:
    """Seconds the distance was below the margin: each sample holds until the next one
    (at most ``_SAMPLE_HOLD_S``, so a gap in the samples is not counted as time below)."""
    total = 0.0
    for (t, d), (t_next, _) in zip(distances, distances[1:]):
        if d < margin:
            total += min(t_next - t, _SAMPLE_HOLD_S)
    return total


def _contact_time(distances: list[tuple]) -> float:
    """Seconds the rt loop was in contact mode (the tool allowed to the receiving hand)."""
    return sum(min(t_next - t, _SAMPLE_HOLD_S)
               for (t, _, _, contact, _), (t_next, *_) in zip(distances, distances[1:])
               if contact)


def _margin_breached(distances: list[tuple], margin: float) -> bool:
    """The margin was broken: the full distance outside contact mode, or, at any time, a
    pair other than the tool and the contact parts (contact mode exempts only those)."""
    return any((not contact and d < margin) or body < margin
               for _, d, body, contact, _ in distances)


def _completed_phases(phases: list[str]) -> list[str]:
    """Phases entered and left again, in order (the last one is still running)."""
    return phases[:-1] if phases and phases[-1] != "idle" else phases


def _solve_stats(solves: list[float], adaptations: list) -> dict | None:
    if not solves:
        return None
    ordered = sorted(solves)
    return {"count": len(solves), "solve_ms_median": ordered[len(ordered) // 2],
            "solve_ms_max": ordered[-1],
            "d_nominal_m": [round(a.d_nominal, 4) for a in adaptations],
            "d_adapted_m": [round(a.d_adapted, 4) for a in adaptations]}


def _loop_stats(state, n_states: int) -> dict | None:
    if state is None:
        return None
    import msgspec
    return {"states_received": n_states,
            "timing_us": msgspec.to_builtins(state.stats) if state.stats else None,
            "counters": msgspec.to_builtins(state.counters)}


def _robot_alarms(run: _Run) -> list:
    """The FANUC emulator's alarm log (its --report), or the faults the Kinova daemon saw."""
    if run.o.robot == "fanuc":
        if not any(child.name == "emulator" for child in run.children):
            return []          # the run ended before the emulator was started
        try:
            return json.loads(run.report_path.read_text())["alarms"]
        except (OSError, ValueError, KeyError):
            return [{"code": "NO-REPORT", "message": "the emulator wrote no report"}]
    if run.watch is None:
        return []
    with run.watch.lock:
        return [{"code": e.code, "message": e.text} for e in run.watch.events
                if e.kind.value in ("alarm", "fault")]


def _event_counts(events: list) -> dict[str, int]:
    counts: dict[str, int] = {}
    for event in events:
        counts[event.kind.value] = counts.get(event.kind.value, 0) + 1
    return counts
