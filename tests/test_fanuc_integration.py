"""Real client against the emulator process over loopback UDP: streaming, limits, underflow."""

from __future__ import annotations

import numpy as np
import pytest

from fanuc_support import RuckigStreamer, bring_up, emulator, stream  # noqa: F401 (fixture)
from handover.adapters.fanuc import codec
from handover.adapters.fanuc.client import StreamMotionClient
from handover.rt_loop.pipeline import Result

pytestmark = pytest.mark.integration

HOME = np.deg2rad([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])
TARGETS = [HOME + np.array([0.6, 0.3, 0.2, 0.8, 0.5, 1.2]),
           HOME + np.array([-0.5, -0.2, 0.4, -0.6, -0.4, -1.0]),
           HOME]


def test_bring_up_then_ruckig_for_10_s_with_no_alarm_and_no_missed_reply(emulator):
    emu = emulator()
    client = StreamMotionClient(emu.config())
    client.configure()
    first = client.activate()
    np.testing.assert_allclose(first.q, HOME, atol=1e-6)
    streamer = RuckigStreamer(client, TARGETS)
    answered = stream(client, streamer, 10.0)
    client.cleanup()
    report = emu.finish()
    c = report["counters"]
    assert report["alarms"] == []
    assert c["threshold_replies"] == 18 and c["stops_without_session"] == 1   # bring-up
    assert c["missed"] == 0 and c["late"] == 0 and c["underflows"] == 0
    assert c["unanswered_statuses"] == 0
    assert c["commands_received"] == client.counters.commands_sent
    assert c["clean_stops"] == 1 and c["unclean_stops"] == 0
    assert client.counters.rejected_commands == 0
    assert answered > 300 and streamer.reached >= 2              # it really moved
    assert "reply_latency" in report


def test_a_commanded_jump_is_refused_by_the_client_and_never_reaches_the_robot(emulator):
    emu = emulator()
    client = bring_up(emu)
    jump = client.latest.q + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    result = client.answer(jump)
    assert not result and result.violation.axis == 6
    assert client.hold()                                           # still answering
    sent = client.counters.commands_sent
    client.cleanup()
    report = emu.finish()
    assert report["alarms"] == []
    assert report["counters"]["commands_received"] == client.counters.commands_sent >= sent
    assert report["counters"]["clean_stops"] == 1


def test_crossing_limits_on_purpose_raises_the_emulator_alarm(emulator):
    emu = emulator()
    client = bring_up(emu)
    wire = np.rad2deg(client.latest.q).tolist()                    # J2 = J3 = 0: no coupling
    wire[0] += 3.0                                                 # bypass the client
    client.sock.sendto(codec.encode_command(codec.Command(
        seq=client.latest.seq, positions=tuple(wire) + (0.0,) * 3)), client.robot)
    outcome = Result.OK
    for _ in range(100):
        client.wait(0.1)
        outcome = client.read(0.0, 0.008)
        if outcome is Result.ERROR:
            break
    assert outcome is Result.ERROR                                 # SYSRDY cleared
    client.cleanup()
    report = emu.finish()
    assert report["alarms"][0]["code"] in ("MOTN-720", "MOTN-721", "MOTN-722")


def test_underflow_alarm_when_the_client_stops_answering(emulator):
    emu = emulator()
    client = StreamMotionClient(emu.config())
    client.configure()
    client.activate()
    for _ in range(20):
        client.wait(0.1)
        if client.poll() is not None:
            assert client.hold()
    outcome = Result.OK
    for _ in range(100):                                           # poll, never answer
        client.wait(0.1)
        outcome = client.read(0.0, 0.008)
        if outcome is Result.ERROR:
            break
    assert outcome is Result.ERROR
    client.cleanup()
    report = emu.finish()
    assert [a["code"] for a in report["alarms"]] == ["MOTN-603"]
    assert report["counters"]["underflows"] == 1
