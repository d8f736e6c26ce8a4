"""Publisher QoS: a subscriber that falls behind the state flood still gets every goal and
phase change (real Zenoh sessions on loopback, through ``handover bench qos``)."""

from __future__ import annotations

import pytest

from handover.bench import qos as qos_bench
from handover.proto.qos import STREAMS, publisher_qos


def test_every_stream_maps_to_a_real_zenoh_setting():
    for stream in STREAMS:
        qos = publisher_qos(stream)
        assert set(qos) == {"congestion_control", "priority"}
    with pytest.raises(KeyError):
        publisher_qos("nonsense")


def test_the_bulk_is_below_everything_that_is_sent_once():
    bulk = {STREAMS[s][1] for s in ("state", "human", "truth")}
    assert bulk == {"DATA"}
    for stream in ("goal", "events", "task_events", "adaptation"):
        assert STREAMS[stream][1] != "DATA", stream


@pytest.mark.integration
def test_a_subscriber_behind_the_state_flood_still_gets_every_goal_and_phase_change():
    """``handover bench qos`` at its defaults: 10 000 states at 2 kHz to an observer that
    needs 3 ms per state. The comparison probe, a goal at the state stream's QoS, shows
    the flood did overrun the observer; the shipped goal and phase streams lose nothing."""
    streams = qos_bench.run([])["streams"]
    assert streams["state"]["received"] < streams["state"]["sent"]
    assert streams["goal_at_state_qos"]["received"] < streams["goal_at_state_qos"]["sent"]
    for name in ("goal", "task_events"):
        assert streams[name]["sent"] == 100 and streams[name]["received"] == 100, streams
