"""The goal-latency measurement of ``handover bench loop``: the relay that timestamps
commands, and one short run with a real daemon, rt process and emulator."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from handover.adapters.fanuc import codec
from handover.bench._goal_latency import CommandTap, measure
from handover.bench.loop import _start_emulator


@pytest.fixture
def relay():
    controller = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    controller.bind(("127.0.0.1", 0))
    controller.settimeout(2.0)
    tap = CommandTap(controller.getsockname())
    tap.start()
    rt = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rt.settimeout(2.0)
    yield controller, tap, rt
    tap.close()
    rt.close()
    controller.close()


def _send(rt, controller, tap, seq, joints_deg):
    rt.sendto(codec.encode_command(codec.Command(seq=seq, positions=(*joints_deg, 0, 0, 0))),
              tap.address)
    data, _ = controller.recvfrom(2048)          # passed on unchanged
    assert codec.decode_command(data).seq == seq


def test_the_relay_passes_both_ways_and_answers_from_its_own_address(relay):
    controller, tap, rt = relay
    rt.sendto(codec.encode_start(), tap.address)
    data, relay_back = controller.recvfrom(2048)
    assert data == codec.encode_start()
    status = codec.Status(seq=1, status=15, time_stamp_ms=8, cartesian=(0.0,) * 9,
                          joints=(0.0,) * 9, current=(0.0,) * 9)
    controller.sendto(codec.encode_status(status), relay_back)
    answer, sender = rt.recvfrom(2048)
    assert codec.decode_status(answer).seq == 1 and sender == tap.address


def test_the_first_command_toward_the_goal_is_found_not_holds_or_moves_away(relay):
    controller, tap, rt = relay
    hold = np.array([10.0, 20.0, -5.0, 0.0, 30.0, 0.0])
    goal = hold + [5.0, 0, 0, 0, 0, 0]
    _send(rt, controller, tap, 1, hold)
    time.sleep(0.01)
    t0 = time.monotonic()
    _send(rt, controller, tap, 2, hold)                    # still holding
    _send(rt, controller, tap, 3, hold - [1e-3, 0, 0, 0, 0, 0])   # away from the goal
    time.sleep(0.005)
    before_toward = time.monotonic()
    _send(rt, controller, tap, 4, hold + [1e-4, 0, 0, 0, 0, 0])   # toward it
    t = tap.first_toward(t0, goal, timeout_s=1.0)
    assert t is not None and t >= before_toward
    assert tap.first_toward(time.monotonic(), goal, timeout_s=0.05) is None   # none since


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_short_run_times_every_goal_through_zenoh(tmp_path):
    emulator, host, port, report = _start_emulator(tmp_path, "--buffer-cycles", "10")
    try:
        out = measure((host, port), tmp_path, goals=4)
    finally:
        emulator.terminate()
        emulator.wait(timeout=20)
    alarms = json.loads(report.read_text()).get("alarms") if report.exists() else "no report"
    assert out["error"] is None and out["measured"] == 4, (
        f"{out['error']}; emulator alarms: {alarms}; daemon log:\n{out['daemon_log']}")
    for kind in ("rpc", "topic"):
        first = out[kind]["first_command"]
        assert first["n"] == 2 and first["missed"] == 0
        assert 0 < first["median_us"] <= first["max_us"]
        assert out[kind]["state_moving"]["missed"] == 0
    assert out["daemon_exit_code"] == 0
