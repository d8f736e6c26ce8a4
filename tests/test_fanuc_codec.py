"""Stream Motion packets: golden bytes from the documented offsets, round trips, bad input."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handover.adapters.fanuc import codec
from handover.adapters.fanuc.codec import MalformedPacket

ONE = "3f800000"          # 1.0f
MINUS_2_5 = "c0200000"    # -2.5f
ZERO = "00000000"


def hexbytes(*parts: str) -> bytes:
    return bytes.fromhex("".join(parts))


def test_start_and_stop_golden_bytes():
    assert codec.encode_start() == hexbytes("00000000", "00000001")
    assert codec.encode_stop() == hexbytes("00000002", "00000001")
    assert codec.encode_start(3, gen_b=True) == hexbytes("000000c8", "00000003")
    assert codec.decode_start(hexbytes("000000c8", "00000003")).gen_b


def test_command_golden_bytes_follow_the_documented_offsets():
    golden = hexbytes(
        "00000001", "00000001", "01020304",   # 0 type, 4 version, 8 seq
        "01", "01", "0005", "00ff",           # 12 last_data, 13 rd type, 14 rd idx, 16 rd mask
        "01", "02", "0007", "0001", "0001",   # 18 data_style, 19 wr type, 20 idx, 22 mask, 24 val
        "0000",                               # 26 unused
        ONE, MINUS_2_5, *[ZERO] * 7)          # 28 f32[9]
    cmd = codec.Command(seq=0x01020304, last_data=True, rd_io_type=1, rd_io_index=5,
                        rd_io_mask=0xFF, data_style=1, wr_io_type=2, wr_io_index=7,
                        wr_io_mask=1, wr_io_value=1,
                        positions=(1.0, -2.5, 0, 0, 0, 0, 0, 0, 0))
    assert len(golden) == codec.COMMAND_SIZE == 64
    assert codec.encode_command(cmd) == golden
    assert codec.decode_command(golden) == cmd


def test_status_golden_bytes_follow_the_documented_offsets():
    golden = hexbytes(
        "00000000", "00000001", "0000002a",   # type 0, version 1, seq 42
        "0d", "01", "0001", "ffff", "0005",   # 12 status, 13 rd type, 14 idx, 16 mask, 18 value
        "00000010",                           # 20 time stamp 16 ms
        ONE, *[ZERO] * 8,                     # 24 Cartesian
        ZERO, MINUS_2_5, *[ZERO] * 7,         # 60 joints
        *[ZERO] * 8, ONE)                     # 96 current
    s = codec.decode_status(golden)
    assert len(golden) == codec.STATUS_SIZE == 132
    assert (s.seq, s.status, s.rd_io_value, s.time_stamp_ms) == (42, 0x0D, 5, 16)
    assert s.has(codec.StatusBit.READY) and s.has(codec.StatusBit.SYSRDY)
    assert s.has(codec.StatusBit.IN_MOTION) and not s.has(codec.StatusBit.COMMAND_RECEIVED)
    assert s.cartesian[0] == 1.0 and s.joints[1] == -2.5 and s.current[8] == 1.0
    assert codec.encode_status(s) == golden


def test_threshold_request_and_response_golden_bytes():
    assert codec.encode_threshold_request(3, codec.LimitKind.JERK) == hexbytes(
        "00000003", "00000001", "00000003", "00000002")
    golden = hexbytes("00000003", "00000001", "00000002", "00000001",   # axis 2, acceleration
                      "000007d0", "00000008",                           # Vmax 2000, interval 8
                      *[ONE] * 20, *[MINUS_2_5] * 20)
    r = codec.decode_threshold_response(golden)
    assert len(golden) == codec.THRESHOLD_RESPONSE_SIZE == 184
    assert (r.axis, r.kind, r.vmax_mm_s, r.interval) == (2, 1, 2000, 8)
    assert r.no_payload == (1.0,) * 20 and r.max_payload == (-2.5,) * 20
    assert codec.encode_threshold_response(r) == golden


def test_gen_b_command_writes_0xffff_at_offset_14_by_default():
    data = codec.encode_command_b(codec.CommandB(seq=7, positions=(1.0,) + (0.0,) * 8))
    assert len(data) == codec.COMMAND_B_SIZE == 344
    assert data[:16] == hexbytes("000000c9", "00000003", "00000007", "00", "01", "ffff")
    assert data[16:24] == hexbytes("3ff0000000000000")      # f64 1.0 at offset 16
    assert codec.decode_command_b(data).data_style == codec.GEN_B_DATA_STYLE_JOINT


def test_gen_b_status_and_capability_sizes_and_offsets():
    s = codec.StatusB(seq=3, status=5, robot_status=1, contact_stop=2, time_stamp_ms=24,
                      cartesian=(0.0,) * 9, joints=(1.0,) + (0.0,) * 8, current=(0.0,) * 9,
                      safety_scale=0.5, io=bytes(range(256)))
    data = codec.encode_status_b(s)
    assert len(data) == codec.STATUS_B_SIZE == 388
    assert data[12:16] == hexbytes("05", "01", "02", "00") and data[16:20] == hexbytes("00000018")
    assert data[56:60] == hexbytes(ONE) and data[128:132] == hexbytes("3f000000")
    assert data[132:] == bytes(range(256))
    assert codec.decode_status_b(data) == s
    cap = codec.Capability(sampling_rate_ms=4, start_move=3)
    assert codec.decode_capability(codec.encode_capability(cap)) == cap
    assert len(codec.encode_capability(cap)) == 28


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(seq=st.integers(0, 2**32 - 1), pos=st.lists(f32, min_size=9, max_size=9),
       last=st.booleans(), io=st.integers(0, 0xFFFF))
def test_command_round_trip(seq, pos, last, io):
    cmd = codec.Command(seq=seq, positions=tuple(pos), last_data=last, wr_io_type=2,
                        wr_io_index=io, wr_io_mask=io, wr_io_value=io)
    assert codec.decode_command(codec.encode_command(cmd)) == cmd


@settings(max_examples=100, deadline=None)
@given(seq=st.integers(0, 2**32 - 1), joints=st.lists(f32, min_size=9, max_size=9),
       bits=st.integers(0, 255))
def test_status_round_trip(seq, joints, bits):
    s = codec.Status(seq=seq, status=bits, time_stamp_ms=seq // 2 * 2, cartesian=tuple(joints),
                     joints=tuple(joints), current=tuple(joints))
    assert codec.decode_status(codec.encode_status(s)) == s


@pytest.mark.parametrize("data", [b"", b"\x00" * 7, b"\x00" * 63, b"\x00" * 65,
                                  codec.encode_stop()])
def test_wrong_size_or_type_is_malformed_never_another_error(data):
    with pytest.raises(MalformedPacket):
        codec.decode_command(data)


def test_threshold_response_with_nan_is_malformed():
    good = codec.encode_threshold_response(codec.ThresholdResponse(
        axis=1, kind=0, vmax_mm_s=2000, interval=8, no_payload=(1.0,) * 20,
        max_payload=(1.0,) * 20))
    bad = good[:24] + hexbytes("7fc00000") + good[28:]
    assert math.isnan(codec._THRESHOLD_RESPONSE.unpack(bad)[6])
    with pytest.raises(MalformedPacket, match="non-finite"):
        codec.decode_threshold_response(bad)


def test_peek_type():
    assert codec.peek_type(b"\x00\x00") is None
    assert codec.peek_type(codec.encode_stop()) == codec.PacketType.STOP
