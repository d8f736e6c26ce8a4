"""Test helpers for the FANUC tests: an in-process emulator stepped by hand, and a real one.

``SteppedController`` owns a ``ControllerEmulator`` whose periods the test advances
(``cycle()``), talking over a real loopback socket, so behaviour tests are exact and
independent of scheduling. ``EmulatorProcess`` runs ``handover sim-robot fanuc`` as a
separate process on a free port for the integration tests.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from handover.adapters.fanuc import codec
from handover.adapters.fanuc.client import StreamMotionClient
from handover.adapters.fanuc.config import FanucConfig, load_fanuc_config
from handover.adapters.fanuc.emulator import ControllerEmulator, EmulatorOptions
from handover.bench.stream import RuckigShuttle

PROFILE = Path(__file__).resolve().parents[1] / "deploy" / "config" / "fanuc_lrmate200id7l.toml"


def smooth_deg(t: float, amplitude: float = 10.0, w: float = np.pi) -> float:
    """A(wt - sin wt): starts at rest with zero acceleration; jerk at most A w^3 deg/s^3."""
    return amplitude * (w * t - np.sin(w * t))


class SteppedController:
    """A raw J519 peer for an in-process emulator whose clock the test advances."""

    def __init__(self, **options) -> None:
        self.emu = ControllerEmulator(EmulatorOptions(host="127.0.0.1", port=0, **options))
        self.sock = self._socket()
        self.addr = self.sock.getsockname()

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
        return s

    def send(self, data: bytes, sock: socket.socket | None = None) -> None:
        addr = self.addr if sock is None else sock.getsockname()
        self.emu.handle(data, addr, time.monotonic())

    def cycle(self, n: int = 1) -> list:
        """Advance n periods; the statuses received (decoded, Gen A or Gen B)."""
        out = []
        for _ in range(n):
            before = self.emu.counters["statuses_sent"]
            self.emu.cycle()
            if self.emu.counters["statuses_sent"] > before:
                data = self.sock.recv(2048)
                out.append(codec.decode_status_b(data) if len(data) == codec.STATUS_B_SIZE
                           else codec.decode_status(data))
        return out

    def start(self, *, gen_b: bool = False):
        """Start a session and advance until READY; the READY status."""
        self.send(codec.encode_start(3 if gen_b else 1, gen_b=gen_b))
        for _ in range(50):
            (status,) = self.cycle()
            if status.status & codec.StatusBit.READY:
                return status
        raise AssertionError("no READY status")

    def command(self, seq: int, q_deg, *, last: bool = False, gen_b: bool = False, **kw) -> None:
        positions = tuple(float(v) for v in q_deg) + (0.0,) * (9 - len(q_deg))
        if gen_b:
            self.send(codec.encode_command_b(codec.CommandB(seq=seq, positions=positions,
                                                            last_data=last, **kw)))
        else:
            self.send(codec.encode_command(codec.Command(seq=seq, positions=positions,
                                                         last_data=last, **kw)))

    def stream(self, positions, *, gen_b: bool = False, first_status=None) -> list:
        """Answer each status with the next position (one per period); the statuses."""
        status = first_status or self.start(gen_b=gen_b)
        statuses = []
        for q in positions:
            self.command(status.seq, q, gen_b=gen_b)
            got = self.cycle()
            statuses.extend(got)
            if got:
                status = got[-1]
        return statuses

    @property
    def alarm_codes(self) -> list[str]:
        return [a["code"] for a in self.emu.alarms]

    def close(self) -> None:
        self.sock.close()
        self.emu.sock.close()


class EmulatorProcess:
    """``handover sim-robot fanuc`` in its own process on a free loopback port."""

    def __init__(self, tmp_path: Path, *extra: str) -> None:
        self.ready_file = tmp_path / f"emulator-{id(self)}.addr"
        self.report_file = tmp_path / f"emulator-{id(self)}.json"
        cmd = [sys.executable, "-m", "handover.clients.cli.main", "sim-robot", "fanuc",
               "--address", "127.0.0.1:0", "--ready-file", str(self.ready_file),
               "--report", str(self.report_file), *extra]
        self.proc = subprocess.Popen(cmd)
        deadline = time.monotonic() + 20.0
        while not self.ready_file.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"emulator did not start (exit {self.proc.poll()})")
            time.sleep(0.02)
        host, port = self.ready_file.read_text().strip().rsplit(":", 1)
        self.address = (host, int(port))

    def config(self, **changes) -> FanucConfig:
        cfg = load_fanuc_config(PROFILE)
        return msgspec.structs.replace(cfg, address=self.address[0], port=self.address[1],
                                       **changes)

    def finish(self) -> dict:
        """SIGTERM, wait, and return the JSON report."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=10)
        return json.loads(self.report_file.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


RuckigStreamer = RuckigShuttle        # one implementation, shared with the bench


def stream(client, streamer: RuckigStreamer, seconds: float, *, rest: bool = True) -> int:
    """Answer every status with the next ruckig samples for ``seconds``; statuses answered.

    With ``rest`` the arm is then brought to rest within the limits (for last_data).
    """
    answered = 0
    end = time.monotonic() + seconds
    while True:
        if time.monotonic() >= end and not streamer.stopping:
            if not rest:
                return answered
            streamer.come_to_rest()
        client.wait(0.1)
        if client.poll() is None:
            continue
        rows = np.array([streamer.step() for _ in client.pending])
        result = client.answer(rows)
        assert result, result
        answered += 1
        if streamer.stopping and streamer.finished:
            return answered


def hold_until_sigterm(host: str, port: int) -> int:
    """A client process: bring-up, hold, and on SIGTERM end the session cleanly."""
    cfg = msgspec.structs.replace(load_fanuc_config(PROFILE), address=host, port=port)
    client = StreamMotionClient(cfg)
    client.stop_on_sigterm()
    client.configure()
    client.activate()
    print("active", flush=True)
    while not client.stop_requested:
        client.wait(0.1)
        if client.poll() is not None:
            assert client.hold()
    client.cleanup()
    print("stopped", flush=True)
    return 0


HOME_DEG_ARG = "0,0,0,0,-90,0"


@pytest.fixture
def emulator(tmp_path):
    """Factory fixture: ``emulator(*extra_args)`` starts an emulator process at home."""
    started = []

    def start(*extra: str) -> EmulatorProcess:
        emu = EmulatorProcess(tmp_path, "--initial-joints-deg", HOME_DEG_ARG, *extra)
        started.append(emu)
        return emu

    yield start
    for emu in started:
        emu.kill()


def bring_up(emu: EmulatorProcess) -> StreamMotionClient:
    """A client brought up against ``emu`` that has taken in its first unanswered status."""
    client = StreamMotionClient(emu.config())
    client.configure()
    client.activate()
    while client.poll() is None:
        client.wait(0.1)
    return client
