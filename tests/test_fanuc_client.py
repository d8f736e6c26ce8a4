"""The Stream Motion client against a scripted robot socket: every packet is the test's.

The "robot" is a plain UDP socket on loopback, so the tests decide exactly which
statuses arrive (gaps, duplicates, garbage, foreign senders) and read back exactly
which commands the client sent.
"""

from __future__ import annotations

import socket
import threading
import time

import msgspec
import numpy as np
import pytest

from fanuc_support import PROFILE, smooth_deg
from handover.adapters.fanuc import codec
from handover.adapters.fanuc.client import LifecycleState, Outcome, StreamMotionClient
from handover.adapters.fanuc.codec import StatusBit
from handover.adapters.fanuc.config import load_fanuc_config
from handover.adapters.fanuc.limits import lrmate_assumed_tables
from handover.models.fanuc_coupling import urdf_to_fanuc
from handover.rt_loop.pipeline import Result

HOME_DEG = (10.0, 20.0, 5.0, 0.0, -90.0, 0.0)          # FANUC convention (J3 = forearm)
READY = StatusBit.READY | StatusBit.SYSRDY | StatusBit.COMMAND_RECEIVED


class ScriptedRobot:
    """A UDP socket playing the controller, one packet at a time."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.address = self.sock.getsockname()
        self.client_addr = None

    def status(self, seq: int, joints=HOME_DEG, bits: int = READY, io_value: int = 0,
               sock: socket.socket | None = None, version: int = codec.VERSION) -> None:
        data = codec.encode_status(codec.Status(
            seq=seq, status=bits, time_stamp_ms=seq * 8, cartesian=codec.ZERO9,
            joints=tuple(joints) + (0.0,) * 3, current=codec.ZERO9, rd_io_value=io_value,
            version=version))
        (sock or self.sock).sendto(data, self.client_addr)

    def recv(self) -> bytes:
        data, addr = self.sock.recvfrom(2048)
        self.client_addr = addr
        return data

    def commands(self, n: int) -> list[codec.Command]:
        out = []
        while len(out) < n:
            data = self.recv()
            if len(data) == codec.COMMAND_SIZE:
                out.append(codec.decode_command(data))
        return out

    def nothing_more(self) -> bool:
        self.sock.settimeout(0.05)
        try:
            self.sock.recv(2048)
            return False
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(1.0)


@pytest.fixture
def robot():
    r = ScriptedRobot()
    yield r
    r.sock.close()


@pytest.fixture
def client(robot):
    cfg = msgspec.structs.replace(load_fanuc_config(PROFILE), address="127.0.0.1",
                                  port=robot.address[1], local_address="127.0.0.1")
    c = StreamMotionClient(cfg, tables=lrmate_assumed_tables())
    c.configure()
    assert codec.decode_stop(robot.recv())                       # defensive Stop first
    robot.status(1)                                              # queued before Start
    first = c.activate()
    assert codec.decode_start(robot.recv()).version == 1
    (cmd,) = robot.commands(1)
    assert cmd.seq == first.seq == 1
    assert cmd.positions[:6] == pytest.approx(HOME_DEG)          # first = current joints
    yield c
    c.sock.close()


def test_configure_queries_every_axis_and_kind(robot):
    cfg = msgspec.structs.replace(load_fanuc_config(PROFILE), address="127.0.0.1",
                                  port=robot.address[1], threshold_timeout_s=0.2)
    c = StreamMotionClient(cfg)
    asked = []

    def serve():
        tables = lrmate_assumed_tables()
        while len(asked) < 18:
            data = robot.recv()
            if len(data) != codec.THRESHOLD_REQUEST_SIZE:
                continue
            req = codec.decode_threshold_request(data)
            asked.append((req.axis, req.kind))
            robot.sock.sendto(codec.encode_threshold_response(tables.response(req.axis, req.kind)),
                              robot.client_addr)

    t = threading.Thread(target=serve)
    t.start()
    c.configure()
    t.join(5)
    assert sorted(asked) == [(a, k) for a in range(1, 7) for k in range(3)]
    np.testing.assert_allclose(c.tables.max_payload, lrmate_assumed_tables().max_payload,
                               rtol=1e-6)
    assert c.state is LifecycleState.INACTIVE
    c.cleanup()


def test_every_status_answered_with_its_seq(client, robot):
    q = client.latest.q
    for seq in range(2, 6):
        robot.status(seq)
        client.wait(1.0)
        status = client.poll()
        assert status.seq == seq and status.ready
        assert client.answer(q)
        assert [c.seq for c in robot.commands(1)] == [seq]
    assert client.counters.commands_sent == 5


def test_catch_up_after_a_status_gap_is_smooth_and_in_order(client, robot):
    home = client.latest.q.copy()

    def trajectory(seq: int) -> np.ndarray:       # seq 1 = t 0, at rest
        q = home.copy()
        q[0] += np.deg2rad(smooth_deg((seq - 1) * 0.008))
        return q

    for seq in range(2, 8):
        robot.status(seq)
        client.wait(1.0)
        client.poll()
        assert client.answer(trajectory(seq))
        robot.commands(1)
    robot.status(10)                              # 8 and 9 lost
    client.wait(1.0)
    client.poll()
    assert list(client.pending) == [8, 9, 10]
    assert client.answer(trajectory(10)).sent == 3
    cmds = robot.commands(3)
    assert [c.seq for c in cmds] == [8, 9, 10]
    for c in cmds:                                # the fill follows the trajectory
        expected = np.rad2deg(urdf_to_fanuc(trajectory(c.seq)))[0]
        assert c.positions[0] == pytest.approx(expected, abs=1e-3)
    assert client.counters.missed_statuses == 2 and client.counters.catch_up_commands == 2


def test_a_jump_is_rejected_before_sending(client, robot):
    robot.status(2)
    client.wait(1.0)
    client.poll()
    q = client.latest.q.copy()
    q[0] += 0.05                                  # 0.05 rad in 8 ms from rest
    result = client.answer(q)
    assert not result and result.outcome == Outcome.LIMIT
    assert result.violation.axis == 1 and "exceeds the limit" in result.reason
    assert robot.nothing_more()
    assert client.counters.rejected_commands == 1 and client.counters.commands_sent == 1
    assert client.write(0.0, 0.008) is Result.OK  # hold is still possible
    assert [c.seq for c in robot.commands(1)] == [2]


@pytest.mark.parametrize("bad, outcome", [
    (np.full(6, np.nan), Outcome.NOT_FINITE),
    (np.array([3.0, 0, 0, 0, 0, 0]), Outcome.OUT_OF_RANGE),                # J1 beyond 120 deg
    (np.array([0.0, 1.5, -0.2, 0, -1.57, 0]), Outcome.OUT_OF_RANGE),       # q3 - q2 < -70 deg
])
def test_bad_positions_are_rejected_before_sending(client, robot, bad, outcome):
    robot.status(2)
    client.wait(1.0)
    client.poll()
    result = client.answer(bad)
    assert result.outcome == outcome and result.reason
    assert robot.nothing_more()


def test_foreign_malformed_and_stale_packets_are_counted_and_ignored(client, robot):
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    robot.status(99, sock=stranger)               # a status from the wrong address
    robot.sock.sendto(b"\x00\x01", robot.client_addr)               # short
    robot.sock.sendto(b"\x00" * 131, robot.client_addr)             # one byte short
    robot.status(3, version=codec.VERSION + 1)     # not the protocol version we started
    robot.status(2)
    robot.status(2)                                                 # duplicate
    robot.status(1)                                                 # out of date
    client.wait(1.0)
    time.sleep(0.05)                              # let all seven datagrams land
    status = client.poll()
    assert status.seq == 2 and client.poll() is None
    assert client.counters.foreign_packets == 1
    assert client.counters.malformed_packets == 3
    assert client.counters.stale_statuses == 2
    stranger.close()


def test_gripper_output_is_written_and_inputs_read(client, robot):
    client.set_gripper(True)
    robot.status(2, io_value=0b100)
    client.wait(1.0)
    status = client.poll()
    assert status.digital_input == 0b100
    assert client.hold()
    (cmd,) = robot.commands(1)
    assert (cmd.wr_io_type, cmd.wr_io_index, cmd.wr_io_mask, cmd.wr_io_value) == (2, 1, 1, 1)
    assert (cmd.rd_io_type, cmd.rd_io_index, cmd.rd_io_mask) == (1, 1, 0xFFFF)


def test_joints_cross_the_boundary_in_radians_and_urdf_convention(client, robot):
    q = client.latest.q
    expected = np.deg2rad([10.0, 20.0, 25.0, 0.0, -90.0, 0.0])      # q3 = J3 + J2
    np.testing.assert_allclose(q, expected, atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(urdf_to_fanuc(q)), HOME_DEG, atol=1e-5)


def test_read_reports_alarm_and_session_end(client, robot):
    robot.status(2, bits=StatusBit.READY)                           # SYSRDY gone: alarm
    client.wait(1.0)
    assert client.read(0.0, 0.008) is Result.ERROR
    robot.status(3, bits=StatusBit.SYSRDY)                          # left IBGN
    client.wait(1.0)
    assert client.read(0.0, 0.008) is Result.DEACTIVATE


def test_commands_never_run_ahead_of_the_newest_status(client, robot):
    result = client.send_command(client.latest.q, seq=5)
    assert result.outcome == Outcome.SEQUENCE
    assert client.answer(client.latest.q).outcome == Outcome.NOTHING_TO_ANSWER
    assert robot.nothing_more()


def test_command_bounds_sit_inside_own_and_table_limits(client):
    bounds = client.command_bounds_rad()
    assert bounds.shape == (3, 6)
    assert np.all(bounds <= client.own_limits_rad + 1e-12)
    table = np.deg2rad(client.tables.lowest_up_to(2000.0, 1.0)) * client.config.table_fraction
    assert np.all(bounds <= table + 1e-12) and np.all(bounds > 0)


def test_a_silent_robot_is_an_error(client, robot):
    assert client.read(0.0, 0.008) is Result.OK
    time.sleep(client.config.status_timeout_s * 1.5)
    assert client.read(0.0, 0.008) is Result.ERROR
    assert "no status from the robot" in client.fault_text
