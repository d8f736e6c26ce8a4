"""Malformed packets at the FANUC client while it streams, from the robot's own address.

tests/test_fanuc_client.py covers a short, a one-byte-short and a foreign status against
a scripted socket, and tests/test_fanuc_faults.py foreign statuses while holding. What
neither does: hundreds of hypothesis-made bad datagrams *from the controller's own
address and port* (the emulator's socket, so the address check cannot filter them)
while a trajectory streams. Every kind must be counted in its own counter and ignored:
wrong sizes, a status-sized packet of another type, a status with a non-finite joint,
184-byte packets (a threshold reply nobody asked for), stale statuses; foreign senders
too. The motion completes, every status is answered, and the controller raises no alarm.

The emulator runs in a thread of this process (``ControllerEmulator.run``) so the test
can send from its socket; its buffer and the client's both keep their defaults.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fanuc_support import PROFILE, RuckigStreamer, stream
from handover.adapters.fanuc import codec
from handover.adapters.fanuc.client import StreamMotionClient
from handover.adapters.fanuc.config import load_fanuc_config
from handover.adapters.fanuc.emulator import ControllerEmulator, EmulatorOptions
from handover.bench.reliability import record
from reliability.conftest import fuzz_settings
from reliability.rig import examples

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

HOME_DEG = np.array([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])
HOME = np.deg2rad(HOME_DEG)
TARGETS = [HOME + np.array([0.4, 0.2, 0.3, 0.5, 0.3, 0.8]), HOME,
           HOME + np.array([-0.3, 0.1, 0.2, -0.4, -0.2, -0.6]), HOME]


def _status(seq: int, joints_deg) -> bytes:
    return codec.encode_status(codec.Status(
        seq=seq, status=0x07, time_stamp_ms=(seq * 8) % 2**32, cartesian=codec.ZERO9,
        joints=tuple(float(x) for x in joints_deg) + (0.0,) * 3, current=codec.ZERO9))


@st.composite
def _datagram(draw) -> tuple[str, bytes, bool]:
    """(the counter it must land in, the datagram, sent from a foreign address)."""
    kind = draw(st.sampled_from(["size", "type", "non_finite", "threshold", "stale",
                                 "foreign"]))
    if kind == "size":
        return "malformed_packets", draw(st.binary(min_size=0, max_size=600).filter(
            lambda b: len(b) not in (codec.STATUS_SIZE, codec.THRESHOLD_RESPONSE_SIZE))), False
    if kind == "type":
        ptype = draw(st.integers(1, 2**32 - 1))
        body = draw(st.binary(min_size=codec.STATUS_SIZE - 4, max_size=codec.STATUS_SIZE - 4))
        return "malformed_packets", struct.pack(">I", ptype) + body, False
    if kind == "non_finite":
        joints = list(HOME_DEG)
        joints[draw(st.integers(0, 5))] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        return "malformed_packets", _status(draw(st.integers(10**6, 2**32 - 1)), joints), False
    if kind == "threshold":
        return "unexpected_packets", draw(st.binary(min_size=codec.THRESHOLD_RESPONSE_SIZE,
                                                    max_size=codec.THRESHOLD_RESPONSE_SIZE)), False
    if kind == "stale":
        joints = HOME_DEG + draw(st.floats(-50, 50))
        return "stale_statuses", _status(draw(st.integers(0, 1)), joints), False
    return "foreign_packets", draw(st.binary(max_size=400)), True


class _Streamer(threading.Thread):
    """Owns the client: streams the targets until ``finish`` is set, then a little more
    (every datagram sent before ``finish`` is drained) and comes to rest."""

    def __init__(self, client: StreamMotionClient) -> None:
        super().__init__(name="streamer", daemon=True)
        self.client = client
        self.answered = 0
        self.error: BaseException | None = None
        self.streaming = threading.Event()
        self.finish = threading.Event()

    def run(self) -> None:
        shuttle = RuckigStreamer(self.client, TARGETS)
        try:
            self.answered = stream(self.client, shuttle, 0.2, rest=False)
            self.streaming.set()
            while not self.finish.is_set():
                self.answered += stream(self.client, shuttle, 0.2, rest=False)
            self.answered += stream(self.client, shuttle, 0.5)
        except BaseException as exc:     # handed to the test thread
            self.error = exc
            self.streaming.set()


def test_bad_datagrams_from_the_robot_address_are_counted_and_ignored_while_streaming():
    emu = ControllerEmulator(EmulatorOptions(host="127.0.0.1", port=0,
                                             initial_joints_deg=HOME_DEG))
    robot = threading.Thread(target=emu.run, name="emulator", daemon=True)
    robot.start()
    cfg = msgspec.structs.replace(load_fanuc_config(PROFILE), address="127.0.0.1",
                                  port=emu.sock.getsockname()[1])
    client = StreamMotionClient(cfg)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        client.configure()
        client.activate()
        client_addr = ("127.0.0.1", client.sock.getsockname()[1])
        n_examples = examples(400, 3000)
        streamer = _Streamer(client)
        streamer.start()
        assert streamer.streaming.wait(10)                # a few statuses in: seq > 1
        before = client.counters.as_dict()
        sent = dict.fromkeys(("malformed_packets", "unexpected_packets", "stale_statuses",
                              "foreign_packets"), 0)

        @fuzz_settings(ci_examples=n_examples, full_examples=n_examples)
        @given(datagram=_datagram())
        def one(datagram) -> None:
            counter, data, foreign = datagram
            (stranger if foreign else emu.sock).sendto(data, client_addr)
            sent[counter] += 1
            time.sleep(0.002)

        one()
        streamer.finish.set()
        streamer.join(timeout=60)
        assert not streamer.is_alive() and streamer.error is None, streamer.error
        after = client.counters.as_dict()
        client.cleanup()
    finally:
        stranger.close()
        emu.stop()
        robot.join(timeout=5)
        emu.sock.close()
    for counter, n in sent.items():
        assert after[counter] - before[counter] == n, (counter, n, before, after)
    assert after["rejected_commands"] == 0 and streamer.answered > 0
    assert emu.alarms == [], emu.alarms
    assert emu.counters["clean_stops"] == 1
    record("bad_input", "fanuc udp datagrams while streaming", count=sum(sent.values()),
           outcome="counted_and_ignored", by_counter=sent)
