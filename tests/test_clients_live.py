"""The client library driving the real processes: a handover cancelled mid-delivery.

``handover sim-robot fanuc`` (the arm at the planner's home), ``handover daemon`` with its
rt process, ``handover planner`` and a simulated person holding a hand out
(``handover perception --source sim``), on loopback Zenoh: the rig of the planner-restart
fault test. ``test_clients_client.py`` produces each client error on purpose against
plain queryables, ``test_daemon_fanuc.py`` drives move / stop / estop / reset through the
client against the real daemon; this is the handover handle against the real planner.
"""

from __future__ import annotations

import pytest

from handover.clients.client import HandoverFailed
from handover.proto.messages import Motion
from reliability.faults_support import FANUC_MARGIN_M, wait_state
from reliability.rig import close_to
from reliability.test_faults_planner_restart import (  # noqa: F401 (rig: the fixture)
    OFFERING, _delivering, _settled_at_home, _window, rig)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]


def test_a_handover_cancelled_mid_delivery_puts_the_tool_back_and_goes_home(rig):
    w = rig.watcher
    rig.start_planner("planner")
    rig.start_person("person-offering", OFFERING)
    handle = rig.client.handover("drill")
    assert handle.object == "drill" and not handle.done
    rig.phases.wait_for("deliver", 0, 30, rig.trouble)
    object_q = next(s for s in list(w.states) if s.gripper is True).goal_q   # grasped there
    under_way = wait_state(w, _delivering, 15, "the arm under way to the hand")

    reply = handle.cancel()
    assert reply.phase == "deliver" and reply.abort is False      # where the cancel found it
    seen = []
    with pytest.raises(HandoverFailed) as failed:
        handle.wait(timeout_s=60, on_phase=seen.append)
    assert failed.value.phase == "cancelled" and handle.done
    phases = [c.phase for c in handle.phases]
    assert seen == handle.phases
    assert phases[-3:] == ["place", "home", "idle"], phases
    assert "release" not in phases and "receive" not in phases     # never handed over

    # the tool went back where it was grasped, the arm home, nothing held or counted
    opened = next(s for s in list(w.states) if s.t > under_way.t and s.gripper is False)
    assert close_to(opened.q, object_q), f"the gripper opened at {opened.q}"
    home = wait_state(w, _settled_at_home, 15, "the arm settled at home")
    status = rig.client.task_status()
    assert (status.phase, status.holding, status.busy) == ("idle", False, False)
    assert status.completed_cycles == 0
    assert home.gripper is False and home.motion is not Motion.PROTECTIVE_STOP

    # the margin held from the cancel to home, and the controller never alarmed
    report = rig.finish()
    assert report["alarms"] == [], report["alarms"]
    span = _window(w, under_way.t, home.t)
    assert span.breaches(FANUC_MARGIN_M) == 0, span.min_guarded_distance()
