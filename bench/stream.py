"""``handover bench stream``: Stream Motion status-to-command reply latency on loopback.

Starts the controller emulator as its own process, brings the real client up against it
and drives a ruckig trajectory from a 1 kHz loop that sleeps to absolute deadlines and
polls the non-blocking socket each tick, as the rt loop does (``--mode event`` wakes on
the socket instead). Reported:

- ``reply_latency`` (the headline): measured by the emulator, from sending status seq n
  to receiving command seq n: two loopback hops, the tick quantisation and the client.
- ``client_latency``: measured by the client, from taking a status in to its command
  leaving (the limit checks and the encoding).
- counters from both sides: statuses unanswered, catch-up commands, alarms, overruns.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TextIO

import msgspec
import numpy as np

__all__ = ["run", "RuckigShuttle"]

_PROFILE = Path(__file__).resolve().parents[1] / "deploy" / "config" / "fanuc_lrmate200id7l.toml"
_HOME_DEG = "0,0,0,0,-90,0"
_HOME = np.deg2rad([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])


class RuckigShuttle:
    """Jerk-limited motion through a list of targets with ruckig, one sample per status.

    Limits are ``scale`` x the client's own bounds; joints 2 and 3 get half of that,
    because the controller checks the coupled axis J3 = q3 - q2, whose rates add both.
    ``come_to_rest()`` switches to the velocity interface with a zero target (ruckig's
    stop example); ``finished`` is then True once the arm is at rest.
    """

    def __init__(self, client, targets: list[np.ndarray], scale: float = 0.9) -> None:
        from ruckig import InputParameter, OutputParameter, Ruckig
        cfg = client.config
        self.otg = Ruckig(6, cfg.period_s)
        self.inp = InputParameter(6)
        self.out = OutputParameter(6)
        share = np.array([1.0, 0.5, 0.5, 1.0, 1.0, 1.0]) * scale
        self.inp.max_velocity = (np.array(cfg.velocity_limit) * share).tolist()
        self.inp.max_acceleration = (np.array(cfg.acceleration_limit) * share).tolist()
        self.inp.max_jerk = (np.array(cfg.jerk_limit) * share).tolist()
        self.inp.current_position = client.latest.q.tolist()
        self.inp.current_velocity = [0.0] * 6
        self.inp.current_acceleration = [0.0] * 6
        self.targets = [np.asarray(t, dtype=float) for t in targets]
        self.index = 0
        self.reached = 0
        self.stopping = False
        self.finished = False
        self.inp.target_position = self.targets[0].tolist()

    def step(self) -> np.ndarray:
        from ruckig import Result
        result = self.otg.update(self.inp, self.out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig failed: {result}")
        self.out.pass_to_input(self.inp)
        self.finished = result == Result.Finished
        if self.finished and not self.stopping:
            self.reached += 1
            self.index = (self.index + 1) % len(self.targets)
            self.inp.target_position = self.targets[self.index].tolist()
        return np.array(self.out.new_position)

    def come_to_rest(self) -> None:
        from ruckig import ControlInterface
        self.stopping = True
        self.inp.control_interface = ControlInterface.Velocity
        self.inp.target_velocity = [0.0] * 6
        self.inp.target_acceleration = [0.0] * 6


def _start_emulator(tmp: Path, period_ms: int) -> tuple[subprocess.Popen, tuple[str, int], Path]:
    ready, report = tmp / "emulator.addr", tmp / "emulator.json"
    proc = subprocess.Popen([sys.executable, "-m", "handover.clients.cli.main", "sim-robot",
                             "fanuc", "--address", "127.0.0.1:0", "--period-ms", str(period_ms),
                             "--initial-joints-deg", _HOME_DEG, "--ready-file", str(ready),
                             "--report", str(report)])
    deadline = time.monotonic() + 20.0
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("the emulator did not start")
        time.sleep(0.02)
    host, port = ready.read_text().strip().rsplit(":", 1)
    return proc, (host, int(port)), report


def _drive(client, shuttle: RuckigShuttle, seconds: float, mode: str) -> tuple[list[float], int]:
    """Answer every status until ``seconds`` have passed and the arm is at rest."""
    from handover.rt_loop.clock import MonotonicClock
    clock = MonotonicClock()
    latencies: list[float] = []
    ticks_late = 0
    end = time.monotonic() + seconds
    deadline = clock.now()
    while True:
        if mode == "tick":
            deadline += 0.001
            woke = clock.sleep_until(deadline)
            if woke - deadline > 0.001:
                ticks_late += 1
                deadline = woke
        else:
            client.wait(0.1)
        if time.monotonic() >= end and not shuttle.stopping:
            shuttle.come_to_rest()
        if client.poll() is None:
            continue
        result = client.answer(np.array([shuttle.step() for _ in client.pending]))
        if not result:
            raise RuntimeError(f"command refused: {result.reason}")
        latencies.append(client.last_reply_latency_s)
        if shuttle.stopping and shuttle.finished:
            return latencies, ticks_late


def run(argv: list[str], progress: TextIO | None = None) -> dict:
    """Bench entry point (see module docstring); returns the figures as a dict."""
    from handover.adapters.fanuc.client import StreamMotionClient
    from handover.adapters.fanuc.config import load_fanuc_config
    from handover.bench.stats import summarize_us

    parser = argparse.ArgumentParser(prog="handover bench stream")
    parser.add_argument("--seconds", type=float, default=30.0, help="streaming time")
    parser.add_argument("--period-ms", type=int, choices=(4, 8), default=8)
    parser.add_argument("--mode", choices=("tick", "event"), default="tick",
                        help="1 kHz polling loop (rt loop) or wake on the socket")
    # `handover bench stream --json` hands its --json on with the options: accept it here.
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.json:
        progress = None
    period_s = args.period_ms / 1000.0
    with tempfile.TemporaryDirectory() as tmp:
        proc, address, report_path = _start_emulator(Path(tmp), args.period_ms)
        try:
            cfg = msgspec.structs.replace(load_fanuc_config(_PROFILE), address=address[0],
                                          port=address[1], period_ms=args.period_ms)
            client = StreamMotionClient(cfg)
            client.configure()
            client.activate()
            if progress:
                print(f"streaming {args.seconds:.0f} s to the emulator at "
                      f"{address[0]}:{address[1]} ({args.mode} mode)", file=progress)
            targets = [_HOME + np.array([0.6, 0.3, 0.2, 0.8, 0.5, 1.2]),
                       _HOME + np.array([-0.5, -0.2, 0.4, -0.6, -0.4, -1.0])]
            shuttle = RuckigShuttle(client, targets)
            latencies, ticks_late = _drive(client, shuttle, args.seconds, args.mode)
            client.cleanup()
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
        report = json.loads(report_path.read_text())
    emulator = report["counters"]
    return {
        "seconds": args.seconds,
        "period_ms": args.period_ms,
        "mode": args.mode,
        "reply_latency": report.get("reply_latency"),
        "client_latency": summarize_us(latencies, period_s),
        "statuses_answered": len(latencies),
        "targets_reached": shuttle.reached,
        "client": client.counters.as_dict(),
        "ticks_late_over_1ms": ticks_late,
        "emulator": {k: emulator[k] for k in ("statuses_sent", "commands_received",
                                              "unanswered_statuses", "missed", "late",
                                              "underflows", "overruns", "alarms")},
        "alarms": report["alarms"],
    }
