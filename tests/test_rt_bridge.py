"""The shared-memory bridge: seqlock slots, event ring, create/attach across processes."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from handover.errors import CommunicationError
from handover.rt_loop.bridge import Bridge, EventKind, Lifecycle, TEXT_BYTES


@pytest.fixture
def bridge():
    b = Bridge.create(None, nq=6, max_human_capsules=4, event_capacity=8)
    yield b
    b.close()
    b.unlink()


def test_attached_side_sees_what_the_creator_wrote(bridge):
    peer = Bridge.attach(bridge.name, nq=6, max_human_capsules=4)
    try:
        bridge.goal.write(goal_id=7, t_mono=12.5, q=np.linspace(0, 1, 6), speed_scale=0.5)
        assert peer.goal.read()
        assert peer.goal.version == 1
        assert int(peer.goal.value["goal_id"]) == 7
        np.testing.assert_array_equal(peer.goal.value["q"], np.linspace(0, 1, 6))
        peer.state.write(lifecycle=Lifecycle.ACTIVE, min_distance=0.3)
        snap = bridge.state.snapshot()
        assert snap["lifecycle"] == Lifecycle.ACTIVE and snap["min_distance"] == 0.3
    finally:
        peer.close()


def test_attach_rejects_a_layout_mismatch(bridge):
    with pytest.raises(CommunicationError, match="nq 6"):
        Bridge.attach(bridge.name, nq=7, max_human_capsules=4)
    with pytest.raises(CommunicationError, match="no shared-memory bridge"):
        Bridge.attach("handover-no-such-bridge", nq=6)


def test_reader_keeps_its_last_good_copy_while_a_write_is_in_progress(bridge):
    bridge.goal.write(goal_id=1, q=np.ones(6), speed_scale=1.0)
    assert bridge.goal.read()
    rec = bridge.goal.begin_write()          # the writer is preempted mid-write
    rec["goal_id"] = 2
    rec["q"] = np.full(6, 2.0)
    assert not bridge.goal.read()
    assert bridge.goal.torn_reads == 1
    assert int(bridge.goal.value["goal_id"]) == 1
    np.testing.assert_array_equal(bridge.goal.value["q"], np.ones(6))
    bridge.goal.end_write()
    assert bridge.goal.read() and int(bridge.goal.value["goal_id"]) == 2
    assert bridge.goal.version == 2


def test_unknown_field_names_the_slot_and_its_fields(bridge):
    with pytest.raises(KeyError, match="slot 'goal' has no field"):
        bridge.goal.write(goal=3)


def test_seqlock_never_hands_out_a_mixed_record_from_a_writer_in_another_process(bridge):
    # The writer process fills every field of the human slot with the same counter value;
    # any copy the reader accepts must therefore be uniform.
    writer = textwrap.dedent(f"""
        import numpy as np
        from handover.rt_loop.bridge import Bridge
        b = Bridge.attach({bridge.name!r}, nq=6, max_human_capsules=4)
        seg = np.zeros((4, 2, 3)); rad = np.zeros(4)
        for i in range(1, 60001):
            rec = b.human.begin_write()
            rec["t_capture_mono"] = i; rec["n"] = i
            seg.fill(i); rad.fill(i)
            rec["segments"] = seg; rec["radii"] = rad
            b.human.end_write()
        b.close()
    """)
    proc = subprocess.Popen([sys.executable, "-c", writer])
    accepted = 0
    try:
        for _ in range(200_000):
            if bridge.human.read(retries=1):
                v = bridge.human.value
                i = float(v["t_capture_mono"])
                assert int(v["n"]) == i
                assert np.all(v["segments"] == i) and np.all(v["radii"] == i)
                accepted += 1
            if proc.poll() is not None:
                break
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == 0
    assert accepted > 0
    bridge.human.read()
    assert float(bridge.human.value["t_capture_mono"]) == 60000


def test_event_ring_is_fifo_and_counts_drops_when_full(bridge):
    ring = bridge.events
    for i in range(8):
        assert ring.try_push(float(i), EventKind.ALARM, i, f"event {i}")
    assert not ring.try_push(8.0, EventKind.FAULT, 8, "one too many")
    assert ring.dropped == 1 and len(ring) == 8
    first = ring.drain(limit=3)
    assert [e.code for e in first] == [0, 1, 2]
    assert first[0].kind is EventKind.ALARM and first[0].text == "event 0"
    assert ring.try_push(9.0, EventKind.STOPPED, 9, "after the drain")
    assert [e.code for e in ring.drain()] == [3, 4, 5, 6, 7, 9]
    assert ring.pop() is None


def test_event_text_is_truncated_to_its_fixed_size(bridge):
    bridge.events.try_push(0.0, EventKind.FAULT, 1, "x" * 500)
    assert bridge.events.pop().text == "x" * TEXT_BYTES
