"""The controller emulator's 14 behaviours (stream_motion.md §6), one or more tests each.

The emulator runs in-process with its periods advanced by the test (``SteppedController``)
and answers over a real loopback socket; each test fails if its behaviour is removed.
"""

from __future__ import annotations

import random
import socket

import numpy as np
import pytest

from fanuc_support import SteppedController, smooth_deg
from handover.adapters.fanuc import codec
from handover.adapters.fanuc.codec import RobotStatusB, StatusBit
from handover.adapters.fanuc.config import EmulatorConfig
from handover.adapters.fanuc.emulator import Faults
from handover.adapters.fanuc.limits import lrmate_assumed_tables

HOME = np.array([0.0, 0.0, 0.0, 0.0, -90.0, 0.0])


# The tests count periods against these, whatever the shipped defaults are.
BUFFERED = EmulatorConfig(buffer_cycles=3, servo_lag_ms=64.0)


@pytest.fixture
def ctl():
    c = make()
    yield c
    c.close()


def make(**options) -> SteppedController:
    options.setdefault("emulator", BUFFERED)
    return SteppedController(initial_joints_deg=HOME, **options)


def hold(n: int) -> list[np.ndarray]:
    return [HOME] * n


def moving(n: int, axis: int = 0, period: float = 0.008) -> list[np.ndarray]:
    out = []
    for k in range(1, n + 1):
        q = HOME.copy()
        q[axis] += smooth_deg(k * period)
        out.append(q)
    return out


# 1 ----------------------------------------------------------------------------------
def test_1_status_every_period_from_one_to_the_sender_until_stop(ctl):
    assert ctl.cycle(3) == []                       # nothing before a Start
    ctl.send(codec.encode_start())
    statuses = ctl.cycle(5)
    assert [s.seq for s in statuses] == [1, 2, 3, 4, 5]
    stamps = [s.time_stamp_ms for s in statuses]
    assert stamps == sorted(stamps) and all(t % 2 == 0 for t in stamps)
    ctl.send(codec.encode_stop())
    assert ctl.cycle(3) == []


# 2 ----------------------------------------------------------------------------------
def test_2_status_bits_follow_ibgn_commands_and_motion(ctl):
    ctl.send(codec.encode_start())
    first = ctl.cycle(3)
    assert all(s.status == StatusBit.SYSRDY for s in first)       # program not at IBGN yet
    ready = ctl.cycle()[0]
    assert ready.status == StatusBit.SYSRDY | StatusBit.READY
    statuses = ctl.stream(moving(60), first_status=ready)
    assert statuses[0].status & StatusBit.COMMAND_RECEIVED
    assert not statuses[0].status & StatusBit.IN_MOTION              # lag: not moving yet
    assert statuses[-1].status & StatusBit.IN_MOTION


def test_2_sysrdy_clears_on_an_alarm(ctl):
    ready = ctl.start()
    ctl.command(ready.seq, HOME + 5.0)                               # jump -> alarm
    (status,) = ctl.cycle()
    assert not status.status & (StatusBit.SYSRDY | StatusBit.READY)


# 3 ----------------------------------------------------------------------------------
def test_3_threshold_replies_are_the_tables(ctl):
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(1.0)
    ctl.send(codec.encode_threshold_request(2, codec.LimitKind.JERK), peer)
    data = peer.recv(2048)
    assert len(data) == 184
    reply = codec.decode_threshold_response(data)
    np.testing.assert_allclose(reply.max_payload,
                               lrmate_assumed_tables().response(2, 2).max_payload, rtol=1e-6)
    assert reply.max_payload[0] > reply.max_payload[-1] > 2690 * 0.99
    peer.close()


def test_3_thresholds_can_be_withheld_while_waiting_at_ibgn():
    ctl = make(thresholds_at_ibgn=False)
    ctl.sock.settimeout(0.05)
    ctl.start()
    ctl.send(codec.encode_threshold_request(1, 0))
    with pytest.raises(TimeoutError):
        ctl.sock.recv(2048)
    assert ctl.emu.counters["thresholds_withheld"] == 1
    ctl.close()


# 4 ----------------------------------------------------------------------------------
def test_4_first_command_must_equal_the_current_position(ctl):
    ready = ctl.start()
    ctl.command(ready.seq, HOME + np.array([0.02, 0, 0, 0, 0, 0]))
    ctl.cycle()
    assert ctl.alarm_codes == ["MOTN-720"]


def test_4_first_command_at_the_current_position_is_accepted(ctl):
    ctl.stream(hold(20))
    assert ctl.alarm_codes == []
    assert ctl.emu.counters["commands_executed"] > 10


# 5 ----------------------------------------------------------------------------------
def test_5_jerk_over_the_table_alarms_stops_and_ignores_later_commands(ctl):
    q = HOME.copy()
    q[0] += 0.005                    # from rest: j = 0.005 / 0.008^3 = 9766 deg/s^3
    ctl.stream(hold(5) + [q] + hold(5))
    assert ctl.alarm_codes == ["MOTN-722"]
    assert ctl.emu.counters["ignored_stopped"] > 0
    np.testing.assert_allclose(ctl.emu.q_exec, HOME)


def test_5_acceleration_over_the_table_alarms(ctl):
    q = HOME.copy()
    q[1] += 0.5                       # a = 0.5 / 0.008^2 = 7813 deg/s^2 > 645 x 1.5
    ctl.stream(hold(5) + [q])
    ctl.cycle(5)
    assert ctl.alarm_codes[0] in ("MOTN-721", "MOTN-722")
    assert "acceleration" in ctl.emu.alarms[0]["message"] or "jerk" in ctl.emu.alarms[0]["message"]


def test_5_a_smooth_motion_within_the_tables_passes(ctl):
    ctl.stream(moving(120))
    assert ctl.alarm_codes == []


def test_5_gen_b_smooths_instead_of_alarming():
    ctl = make()
    q = HOME.copy()
    q[0] += 0.005
    ctl.stream(hold(5) + [q] * 40, gen_b=True)
    assert ctl.alarm_codes == []
    assert ctl.emu.counters["smoothed"] > 0
    assert abs(ctl.emu.q_exec[0] - q[0]) < 1e-3          # it got there, within the limits
    ctl.close()


# 6 ----------------------------------------------------------------------------------
def test_6_underflow_alarms_in_alarm_mode(ctl):
    ready = ctl.start()
    ctl.stream(hold(5), first_status=ready)
    ctl.cycle(10)                                        # client went silent
    assert ctl.alarm_codes == ["MOTN-603"]


def test_6_underflow_coasts_then_stops_without_alarm_in_coast_mode():
    ctl = make(emulator=EmulatorConfig(underflow="coast", coast_cycles=10))
    ctl.stream(moving(40))
    moving_at = ctl.emu.q_exec[0]
    statuses = ctl.cycle(30)
    assert ctl.alarm_codes == []
    coast_end = ctl.emu.q_exec[0]
    assert coast_end > moving_at                          # kept going ...
    assert not statuses[-1].status & StatusBit.READY      # ... then stopped, left IBGN
    ctl.cycle(5)
    assert ctl.emu.q_exec[0] == coast_end
    ctl.close()


def test_6_a_single_missing_command_is_bridged_from_the_buffer(ctl):
    status = ctl.start()
    positions = moving(30)
    for k, q in enumerate(positions):
        if k != 10:                                      # lost on the way
            ctl.command(status.seq, q)
        status = ctl.cycle()[0]
    assert ctl.alarm_codes == []
    assert ctl.emu.counters["missed"] == 1


# 7 ----------------------------------------------------------------------------------
def test_7_sequence_rules(ctl):
    status = ctl.start()
    ctl.command(status.seq, HOME)
    status = ctl.cycle()[0]
    ctl.command(status.seq + 5, HOME)                    # ahead of the newest status
    assert ctl.emu.counters["ahead"] == 1
    q = HOME.copy()
    q[0] += 0.0005
    ctl.command(status.seq, HOME)
    ctl.command(status.seq, q)                           # duplicate seq: the latest wins
    assert ctl.emu.counters["duplicates"] == 1
    s2 = ctl.cycle()[0]
    s3 = ctl.cycle()[0]
    ctl.command(s3.seq, q)
    ctl.command(s2.seq, q)                               # out of order
    assert ctl.emu.counters["reordered"] == 1
    ctl.cycle(2)                                         # executes s2.seq - 1 and s2.seq
    ctl.command(s2.seq, q)                               # after its execution cycle
    assert ctl.emu.counters["late"] == 1
    assert ctl.emu.q_exec[0] == pytest.approx(q[0], abs=1e-6)
    assert ctl.alarm_codes == []


# 8 ----------------------------------------------------------------------------------
def test_8_last_data_leaves_ibgn_ignores_later_commands_status_continues(ctl):
    status = ctl.start()
    ctl.stream(hold(5), first_status=status)
    status = ctl.cycle()[0]
    ctl.command(status.seq, HOME, last=True)
    statuses = ctl.cycle(6)
    assert not statuses[-1].status & StatusBit.READY
    ctl.command(statuses[-1].seq, HOME)
    assert ctl.emu.counters["ignored_after_last"] == 1
    assert len(ctl.cycle(3)) == 3 and ctl.alarm_codes == []


# 9 ----------------------------------------------------------------------------------
def test_9_stop_without_last_data_is_unclean(ctl):
    ctl.stream(hold(10))
    ctl.send(codec.encode_stop())
    assert ctl.emu.counters["unclean_stops"] == 1 and ctl.emu.counters["clean_stops"] == 0


def test_9_stop_after_last_data_is_clean(ctl):
    status = ctl.start()
    ctl.command(status.seq, HOME, last=True)
    ctl.cycle(5)
    ctl.send(codec.encode_stop())
    assert ctl.emu.counters["clean_stops"] == 1 and ctl.emu.counters["unclean_stops"] == 0


# 10 ---------------------------------------------------------------------------------
def test_10_foreign_start_raises_host_380_and_gets_no_status(ctl):
    ctl.start()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(0.05)
    ctl.send(codec.encode_start(), other)
    ctl.cycle(3)
    assert ctl.alarm_codes == ["HOST-380"]
    with pytest.raises(TimeoutError):
        other.recv(2048)
    other.close()


def test_10_unknown_packet_type_raises_host_380(ctl):
    ctl.send(b"\x00\x00\x00\x63" + b"\x00" * 12)
    assert ctl.alarm_codes == ["HOST-380"]
    assert ctl.emu.counters["unknown_packets"] == 1


def test_10_version_above_usable_gets_an_alarm_and_no_status(ctl):
    ctl.send(codec.encode_start(2))
    assert ctl.cycle(3) == []
    assert ctl.alarm_codes == ["HOST-VERSION"]


# 11 ---------------------------------------------------------------------------------
def test_11_changing_data_style_raises_motn_156(ctl):
    status = ctl.start()
    ctl.command(status.seq, HOME)
    status = ctl.cycle()[0]
    ctl.command(status.seq, HOME, data_style=codec.DataStyle.CARTESIAN)
    assert ctl.alarm_codes == ["MOTN-156"]


def test_11_gen_b_offset_14_zero_reads_joints_as_xyzwpr_and_estops():
    ctl = make()
    status = ctl.start(gen_b=True)
    ctl.command(status.seq, HOME, gen_b=True, data_style=0)
    statuses = ctl.cycle(4)
    assert statuses[-1].robot_status & RobotStatusB.E_STOPPED
    ctl.close()


# 12 ---------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e6, 171.0])
def test_12_bad_values_raise_motn_625(ctl, bad):
    status = ctl.start()
    q = HOME.copy()
    q[0] = bad
    ctl.command(status.seq, q)
    assert ctl.alarm_codes == ["MOTN-625"]


# 13 ---------------------------------------------------------------------------------
def test_13_feedback_lags_the_command_by_buffer_plus_servo_lag():
    ctl = make(emulator=EmulatorConfig(servo_lag_ms=40.0, buffer_cycles=3))
    status = ctl.start()
    positions = moving(40)
    commanded_at = {}
    for q in positions:
        ctl.command(status.seq, q)
        commanded_at[round(q[0], 6)] = status.seq
        status = ctl.cycle()[0]
        key = round(status.joints[0], 6)
        if key in commanded_at and key != round(HOME[0], 6):
            lag = status.seq - commanded_at[key]
    assert lag == 3 + 5                                  # 3 buffered + 40 ms / 8 ms
    ctl.close()


def test_13_fault_injection_drops_duplicates_reorders_and_delays():
    now = 100.0
    assert Faults(drop=1.0, rng=random.Random(1)).apply("x", now) == []
    assert Faults(duplicate=1.0, rng=random.Random(1)).apply("x", now) == [(now, "x")] * 2
    (due, _), = Faults(reorder=1.0, period_s=0.008, rng=random.Random(1)).apply("x", now)
    assert due == pytest.approx(now + 0.012)
    (due, _), = Faults(delay_prob=1.0, delay_s=0.05, rng=random.Random(1)).apply("x", now)
    assert due == pytest.approx(now + 0.05)
    f = Faults(drop=0.05, rng=random.Random(7))
    kept = sum(len(f.apply(i, now)) for i in range(4000))
    assert 3700 < kept < 3900 and f.counts["dropped"] == 4000 - kept


def test_13_dropped_statuses_never_reach_the_peer():
    ctl = make(faults_out=dict(drop=1.0))
    ctl.sock.settimeout(0.05)
    ctl.send(codec.encode_start())
    ctl.emu.cycle()
    with pytest.raises(TimeoutError):
        ctl.sock.recv(2048)
    assert ctl.emu.faults_out.counts["dropped"] == 1
    ctl.close()


# 14 ---------------------------------------------------------------------------------
def test_14_estop_sequence_in_error_then_no_motion_possible_then_e_stopped():
    ctl = make()
    status = ctl.start(gen_b=True)
    ctl.stream(moving(30), gen_b=True, first_status=status)
    ctl.emu.request_estop()
    frozen = ctl.emu.q_exec.copy()
    s1, s2, s3, s4 = ctl.cycle(4)
    assert s1.robot_status & RobotStatusB.IN_ERROR and s1.status & StatusBit.SYSRDY
    assert not s1.robot_status & RobotStatusB.E_STOPPED
    assert not s2.status & StatusBit.SYSRDY and not s2.robot_status & RobotStatusB.E_STOPPED
    assert s3.robot_status & RobotStatusB.E_STOPPED and s4.seq == s3.seq + 1
    np.testing.assert_array_equal(ctl.emu.q_exec, frozen)
    assert "SRVO-001" in ctl.alarm_codes
    ctl.close()


def test_digital_outputs_are_kept_and_read_back(ctl):
    status = ctl.start()
    ctl.command(status.seq, HOME, wr_io_type=2, wr_io_index=1, wr_io_mask=0b101,
                wr_io_value=0b101, rd_io_type=2, rd_io_index=1, rd_io_mask=0xFF)
    (status,) = ctl.cycle()
    assert status.rd_io_value == 0b101
    assert ctl.emu.io[(2, 1)] and not ctl.emu.io.get((2, 2), False) and ctl.emu.io[(2, 3)]
