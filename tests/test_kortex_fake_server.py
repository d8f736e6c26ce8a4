"""The fake Gen3 in its own process (``handover sim-robot kinova``) behind RemoteFakeBackend.

Real process, real TCP on 127.0.0.1. Waiting is bounded polling for a behaviour (the arm
moving, stopping), never an assertion on elapsed time.
"""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from handover.adapters.kortex.backend import (
    ArmState, DeadmanTripped, KortexDisconnected, KortexEmergencyStopped,
    KortexInvalidParameter, KortexTimeout,
)
from handover.adapters.kortex.fake import Gen3Params
from handover.adapters.kortex.fake_server import RemoteFakeBackend

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def server():
    proc = subprocess.Popen(
        [sys.executable, "-m", "handover", "sim-robot", "kinova", "--port", "0",
         "--q0-deg", "0", "20", "0", "-30", "0", "40", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "listening on 127.0.0.1:" in line, proc.stderr.read()
    port = int(line.rsplit(":", 1)[1])
    yield proc, port
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=5)


@pytest.fixture
def arm(server):
    _, port = server
    client = RemoteFakeBackend("127.0.0.1", port, call_timeout_s=0.2, deadman_timeout_s=0.1)
    connect_retrying(client)
    client.clear_faults()
    client.stop()
    wait_for(lambda: np.all(client.refresh_feedback().dq == 0.0))
    yield client
    client.close()


def connect_retrying(client, attempts=100):
    for _ in range(attempts):
        try:
            client.connect()
            return
        except KortexDisconnected:
            time.sleep(0.02)
    raise AssertionError("the fake server never accepted the connection")


def moving_while_sending(arm, speeds):
    """A live control loop: send, then look; True once joint_5 moves."""
    arm.send_joint_speeds(speeds)
    return arm.refresh_feedback().dq[4] != 0.0


def wait_for(predicate, attempts=200, pause=0.02):
    for _ in range(attempts):
        if predicate():
            return
        time.sleep(pause)
    raise AssertionError("condition not reached")


def test_feedback_crosses_the_process_boundary(arm):
    fb = arm.refresh_feedback()
    assert fb.q == pytest.approx(np.radians([0, 20, 0, -30, 0, 40, 0]))
    assert fb.arm_state == ArmState.SERVOING_READY
    assert fb.gripper_opening == pytest.approx(0.085)


def test_speeds_sent_remotely_move_the_arm_and_persist(server, arm):
    arm.close()
    # a long deadman, so that nothing but the arm's own behaviour is observed here
    patient = RemoteFakeBackend("127.0.0.1", server[1], call_timeout_s=0.2,
                                deadman_timeout_s=30.0)
    connect_retrying(patient)
    try:
        patient.send_joint_speeds([0, 0, 0, 0, 0.5, 0, 0])      # sent once, never again
        wait_for(lambda: patient.refresh_feedback().dq[4] == pytest.approx(0.5))
        q1 = patient.refresh_feedback().q[4]
        wait_for(lambda: abs(patient.refresh_feedback().q[4] - q1) > 0.05)
        assert patient.refresh_feedback().dq[4] == pytest.approx(0.5)
        patient.stop()
        wait_for(lambda: patient.refresh_feedback().dq[4] == 0.0)
    finally:
        patient.close()


def test_gripper_opening_travels_the_link(arm):
    arm.send_gripper_opening(0.04)
    wait_for(lambda: arm.refresh_feedback().gripper_opening == pytest.approx(0.04))
    arm.send_gripper_opening(0.085)


def test_wrong_joint_count_is_refused_by_the_fake(arm):
    with pytest.raises(KortexInvalidParameter) as info:
        arm.send_joint_speeds([0.1] * 6)
    assert info.value.sub_code == 3


def test_estop_rejects_commands_until_faults_are_cleared(arm):
    arm.emergency_stop()
    assert arm.refresh_feedback().in_fault
    with pytest.raises(KortexEmergencyStopped):
        arm.send_joint_speeds([0.1] * 7)
    arm.clear_faults()
    arm.stop()                           # the failed command's Stop left nothing to undo
    wait_for(lambda: moving_while_sending(arm, [0, 0, 0, 0, 0.1, 0, 0]))


def test_deadman_stops_the_fake_arm_when_the_loop_stalls(arm):
    wait_for(lambda: moving_while_sending(arm, [0, 0, 0, 0, 0.6, 0, 0]))
    # the control loop stalls: no more commands. The deadman thread must stop the arm.
    wait_for(lambda: arm.deadman.trips == 1)
    wait_for(lambda: arm.refresh_feedback().dq[4] == 0.0)
    with pytest.raises(DeadmanTripped):
        arm.send_joint_speeds([0, 0, 0, 0, 0.6, 0, 0])
    arm.stop()
    arm.send_joint_speeds([0, 0, 0, 0, 0.0, 0, 0])


def test_dropped_replies_are_timeouts_and_late_replies_are_discarded(arm):
    arm.inject(drop_replies=1)
    with pytest.raises(KortexTimeout):
        arm.refresh_feedback()
    assert arm.refresh_feedback().arm_state == ArmState.SERVOING_READY
    arm.inject(latency_s=0.3)
    with pytest.raises(KortexTimeout):
        arm.refresh_feedback()           # its reply comes after we gave up
    arm.inject(latency_s=0.0)            # reads past the late reply to its own
    fb = arm.refresh_feedback()
    assert fb.arm_state == ArmState.SERVOING_READY
    assert arm.late_replies == 1


def test_disconnect_refuses_for_a_while_and_the_arm_keeps_moving(arm):
    arm.send_joint_speeds([0, 0, 0, 0, 0.3, 0, 0])
    arm.inject(disconnect_s=0.3)
    with pytest.raises(KortexDisconnected):
        arm.refresh_feedback()
    # While the link is down the deadman cannot reach the arm (the speeds persist); it
    # keeps trying and stops the arm as soon as the link is back.
    wait_for(lambda: arm.deadman.stall_errors >= 1)
    assert arm.deadman.trips == 0
    connect_retrying(arm)
    wait_for(lambda: arm.deadman.trips == 1)
    wait_for(lambda: arm.refresh_feedback().dq[4] == 0.0)
    arm.stop()


def test_a_disconnect_drops_every_client_and_both_reconnect_after_the_window(server, arm):
    _, port = server
    arm.close()
    # the link that drives the arm: its deadman must not trip before the link is cut
    mover = RemoteFakeBackend("127.0.0.1", port, call_timeout_s=0.2, deadman_timeout_s=0.5)
    injector = RemoteFakeBackend("127.0.0.1", port, call_timeout_s=0.2)
    connect_retrying(mover)
    connect_retrying(injector)
    try:
        wait_for(lambda: moving_while_sending(mover, [0, 0, 0, 0, 0.3, 0, 0]))
        q_cut = injector.refresh_feedback().q
        injector.inject(disconnect_s=1.0)
        with pytest.raises(KortexDisconnected):
            mover.refresh_feedback()          # cut too, though it never asked for it
        with pytest.raises(KortexDisconnected):
            injector.refresh_feedback()
        with pytest.raises(KortexDisconnected):
            injector.connect()                # refused while the window is open
        # the arm still runs the last speeds: the mover's deadman cannot reach it
        wait_for(lambda: mover.deadman.stall_errors >= 1)
        assert mover.deadman.trips == 0
        connect_retrying(mover, attempts=500)
        connect_retrying(injector, attempts=500)
        wait_for(lambda: mover.deadman.trips == 1)
        wait_for(lambda: np.all(injector.refresh_feedback().dq == 0.0))
        q = mover.refresh_feedback().q
        params = Gen3Params()
        assert np.all(q >= params.q_lower) and np.all(q <= params.q_upper)
        travel = (q[4] - q_cut[4]) % (2 * np.pi)          # joint_5 is continuous
        assert 0.1 < travel < np.pi            # it did move on while the link was down
    finally:
        mover.stop()
        mover.close()
        injector.close()


def test_sigterm_ends_the_server_cleanly(server):
    proc, _ = server
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    assert "fake Gen3 stopped after" in proc.stderr.read()


def test_a_busy_port_is_a_one_line_user_error():
    import socket
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        run = subprocess.run([sys.executable, "-m", "handover", "sim-robot", "kinova",
                              "--port", str(port)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 2
    assert f"cannot listen on 127.0.0.1:{port}" in run.stderr and "Traceback" not in run.stderr
