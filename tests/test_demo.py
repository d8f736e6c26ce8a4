"""``handover demo`` end to end, one run per robot, as a user runs it (a subprocess).

Each run starts the robot stand-in, the daemon, the planner and the simulated person as
real processes on loopback Zenoh and must complete the shipped scenario's handover. The
test reads what the demo wrote: summary.json (completed, the margin never breached, no
robot alarm), the two figures, and the MCAP recording through the mcap library. It also
checks that no process of the demo outlives it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.integration

# Every cycle passes these in order; wait_take, retreat and wait_return are skipped when the
# person takes the tool while the arm still follows the hand, or hands it back early.
_PHASES = ["reach_object", "grasp", "deliver", "release", "receive", "grasp_back",
           "return_tool", "place", "home", "idle"]


def _demo_pids(out: Path) -> list[int]:
    """Live processes whose command line names this demo's output directory."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if str(out) in cmd and int(entry.name) != os.getpid():
                pids.append(int(entry.name))
    return pids


def _run_demo(robot: str, out: Path) -> tuple[subprocess.CompletedProcess, dict]:
    proc = subprocess.run([sys.executable, "-m", "handover", "demo", "--robot", robot,
                           "--out", str(out)], capture_output=True, text=True, timeout=170)
    return proc, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def fanuc_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo-fanuc"
    return (out, *_run_demo("fanuc", out))


def test_fanuc_demo_completes_a_handover_records_it_and_plots_it(fanuc_demo):
    out, proc, summary = fanuc_demo
    _check_completed_run("fanuc", out, proc, summary)


def test_fanuc_demo_keeps_the_margin(fanuc_demo):
    """Judged against the simulated person's true pose: the controller's own distance also
    drops whenever the keypoint hold grows a part over a dropout, which is not the person
    moving (summary ``perceived_margin_breached`` reports that view)."""
    _out, _proc, summary = fanuc_demo
    _check_margin(summary)


def test_kinova_demo_completes_a_handover_and_keeps_the_margin(tmp_path):
    out = tmp_path / "demo-kinova"
    proc, summary = _run_demo("kinova", out)
    _check_completed_run("kinova", out, proc, summary)
    _check_margin(summary)


def _check_margin(summary: dict) -> None:
    truth = summary["true_clearance"]
    assert summary["margin_judged_on"] == "true person" and truth["judged_states"] > 0
    assert not summary["margin_breached"], (
        f"the arm came to {truth['min_guarded_m']:.3f} m of the person (margin "
        f"{summary['margin_m']} m) for {truth['time_below_margin_s']} s")
    assert truth["min_guarded_m"] >= summary["margin_m"] and truth["time_below_margin_s"] == 0.0


def _check_completed_run(robot: str, out: Path, proc, summary: dict) -> None:
    _check_artifacts(robot, out, summary)
    assert summary["outcome"] == "completed", f"{summary['outcome']}\n{proc.stderr[-3000:]}"
    assert summary["elapsed_s"] < 120.0
    done = summary["phases_completed"]
    # wait_take goes back to deliver when the hand moves: a phase may recur in a row
    seen = [p for p in done if p in _PHASES]
    assert [p for i, p in enumerate(seen) if i == 0 or p != seen[i - 1]] == _PHASES, done
    assert summary["adaptation"]["count"] >= 1 and summary["adaptation"]["solve_ms_max"] > 0
    assert summary["loop"]["states_received"] > 0
    assert all(code in (0, -15) for code in summary["exit_codes"].values()), summary["exit_codes"]
    # the stdout line is the same verdict
    verdict = json.loads(proc.stdout.strip().splitlines()[-1])
    assert verdict["completed"] is True and verdict["robot_alarms"] == 0
    # the process exits 0 only without a margin breach
    assert proc.returncode == (1 if summary["margin_breached"] else 0)


def _check_artifacts(robot: str, out: Path, summary: dict) -> None:
    """What every run must leave, completed or not: no alarm, figures, a full recording,
    no process behind."""
    assert summary["robot_alarms"] == []
    # figures
    adapted = bool(summary.get("adaptation"))   # the capsule figure needs one adaptation
    for name in ("profile.png", "capsules.png") if adapted else ("profile.png",):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    # the recording: every stream of the run, readable by the mcap library
    with (out / "demo.mcap").open("rb") as f:
        reader = make_reader(f)
        topics = {channel.topic for channel in reader.get_summary().channels.values()}
        counts: dict[str, int] = {}
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic.endswith("/task/events"):
                json.loads(message.data)
    name = "fanuc" if robot == "fanuc" else "gen3"
    streams = ("state", "goal", "human", "sim/truth", "task/events") + \
        (("task/adaptation",) if adapted else ())
    for stream in streams:
        assert f"handover/{name}/{stream}" in topics, topics
        assert counts.get(f"handover/{name}/{stream}", 0) > 0, stream
    # nothing of the demo is left running
    assert _demo_pids(out) == []


def test_demo_refuses_a_scenario_of_the_other_robot(tmp_path):
    scenario = Path(__file__).parent / "scenarios" / "kinova_workpiece_handover.toml"
    out = tmp_path / "wrong"
    proc = subprocess.run([sys.executable, "-m", "handover", "demo", "--robot", "fanuc",
                           "--scenario", str(scenario), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["completed"] and "is for kinova_gen3_7dof" in summary["outcome"]
    assert summary["exit_codes"] == {}                     # nothing was started
    assert _demo_pids(out) == []


def test_ctrl_c_stops_every_process_of_the_demo(tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "handover", "demo", "--out", str(out),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not (out / "planner.log").exists():          # emulator and daemon are up
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
        time.sleep(0.1)
    assert len(_demo_pids(out)) >= 2
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"every process stopped" in err
    assert _demo_pids(out) == []
