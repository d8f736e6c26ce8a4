"""KortexBackend against duck-typed stand-ins for kortex_api, written from scratch.

The stand-ins are strict where a mistake would hurt on the real arm: message fields are
typed and closed (a typo or a float in an int field raises, as protobuf does), service
calls take the message positionally and ``options=`` by keyword only and refuse to run
without a timeout far below the API's 10 s default, and the arm refuses speeds above its
hard limit in deg/s (so radians sent as degrees or the reverse show up).
"""

import threading

import numpy as np
import pytest

from handover.adapters.kortex.backend import (
    ArmState, DeadmanTripped, KortexEmergencyStopped, KortexInvalidParameter,
    KortexSessionError, KortexTimeout,
)
from handover.adapters.kortex.config import Credentials, KortexConfig
from handover.adapters.kortex.fake import ManualClock
from handover.adapters.kortex.kortex_backend import INSTALL_HINT, KortexBackend, load_kortex_api
from handover.errors import ConfigError


# --- stand-ins ------------------------------------------------------------------------

class Msg:
    """A closed, typed message: unknown fields and wrong types raise, like protobuf."""

    FIELDS: dict = {}

    def __init__(self):
        for name, kind in self.FIELDS.items():
            object.__setattr__(self, name, Repeated(kind) if isinstance(kind, tuple)
                               else kind() if issubclass(kind, Msg) else kind())

    def __setattr__(self, name, value):
        kind = self.FIELDS.get(name)
        if kind is None:
            raise AttributeError(f"{type(self).__name__} has no field {name!r}")
        if isinstance(kind, tuple) or issubclass(kind, Msg):
            raise AttributeError(f"{name} is a message field; assign into it")
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not kind and not (kind is float and isinstance(value, np.floating)):
            raise TypeError(f"{type(self).__name__}.{name} takes {kind.__name__}, "
                            f"got {type(value).__name__}")
        object.__setattr__(self, name, value)


class Repeated(list):
    def __init__(self, kind):
        super().__init__()
        self._kind = kind[0]

    def add(self):
        item = self._kind()
        self.append(item)
        return item


class JointSpeed(Msg):
    FIELDS = {"joint_identifier": int, "value": float, "duration": int}


class JointSpeeds(Msg):
    FIELDS = {"joint_speeds": (JointSpeed,)}


class ServoingModeInformation(Msg):
    FIELDS = {"servoing_mode": int}


class Finger(Msg):
    FIELDS = {"finger_identifier": int, "value": float}


class Gripper(Msg):
    FIELDS = {"finger": (Finger,)}


class GripperCommand(Msg):
    FIELDS = {"mode": int, "gripper": Gripper}


class CreateSessionInfo(Msg):
    FIELDS = {"username": str, "password": str, "session_inactivity_timeout": int,
              "connection_inactivity_timeout": int}


class RouterClientSendOptions(Msg):
    FIELDS = {"timeout_ms": int, "andForget": bool, "delay_ms": int}

    def __init__(self):
        super().__init__()
        self.timeout_ms = 10000


class KServerException(Exception):
    def __init__(self, code, sub_code, text="refused"):
        super().__init__(text)
        self._code, self._sub = code, sub_code

    def get_error_code(self):
        return self._code

    def get_error_sub_code(self):
        return self._sub


class StandInArm:
    """The robot behind the stand-ins: degrees, [0, 360) positions, a call log."""

    HARD_LIMIT_DEG_S = [80.0] * 4 + [70.0] * 3

    def __init__(self):
        self.calls = []                        # (name, timeout_ms)
        self.positions_deg = [350.0, 10.0, 180.0, 300.0, 0.0, 45.0, 90.0]
        self.speeds_deg_s = [0.0] * 7
        self.torques = [1.5, -2.0, 0.0, 0.5, 0.1, 0.0, -0.1]
        self.actuator_count = 7
        self.active_state = 7
        self.fail = {}                         # method name -> exception to raise once
        self.gripper_percent = 25.0
        self.stopped = threading.Event()

    def record(self, name, options):
        if not isinstance(options, RouterClientSendOptions):
            raise TypeError(f"{name}: options must be RouterClientSendOptions")
        if options.timeout_ms > 1000:
            raise AssertionError(f"{name} called with timeout_ms={options.timeout_ms}")
        self.calls.append((name, options.timeout_ms))
        exc = self.fail.pop(name, None)
        if exc is not None:
            raise exc

    def names(self):
        return [n for n, _ in self.calls]


ARM: StandInArm


class TCPTransport:
    def __init__(self):
        self.connected_to = None

    def connect(self, ip, port):
        if not isinstance(ip, str) or not isinstance(port, int):
            raise TypeError("connect(ip: str, port: int)")
        ARM.calls.append(("transport.connect", (ip, port)))
        self.connected_to = (ip, port)

    def disconnect(self):
        ARM.calls.append(("transport.disconnect", None))


class RouterClient:
    def __init__(self, transport, error_callback):
        assert isinstance(transport, TCPTransport) and callable(error_callback)
        self.transport, self.error_callback = transport, error_callback


class SessionManager:
    def __init__(self, router):
        assert isinstance(router, RouterClient)

    def CreateSession(self, create_session_info, *, options):
        assert isinstance(create_session_info, CreateSessionInfo)
        ARM.session_info = create_session_info
        ARM.record("CreateSession", options)

    def CloseSession(self, *, options):
        ARM.record("CloseSession", options)


class BaseClient:
    def __init__(self, router):
        assert isinstance(router, RouterClient)

    def SetServoingMode(self, servoingmodeinformation, deviceId=0, *, options):
        assert isinstance(servoingmodeinformation, ServoingModeInformation)
        ARM.servoing_mode = servoingmodeinformation.servoing_mode
        ARM.record("SetServoingMode", options)

    def GetActuatorCount(self, deviceId=0, *, options):
        ARM.record("GetActuatorCount", options)
        return type("ActuatorInformation", (), {"count": ARM.actuator_count})()

    def SendJointSpeedsCommand(self, jointspeeds, deviceId=0, *, options):
        assert isinstance(jointspeeds, JointSpeeds)
        ARM.record("SendJointSpeedsCommand", options)
        ids = [s.joint_identifier for s in jointspeeds.joint_speeds]
        if ids != list(range(ARM.actuator_count)):
            raise KServerException(3, 3, f"joint identifiers {ids}")
        for s, lim in zip(jointspeeds.joint_speeds, StandInArm.HARD_LIMIT_DEG_S):
            if abs(s.value) > lim or s.duration != 0:
                raise KServerException(3, 3, f"speed {s.value} deg/s")
        ARM.speeds_deg_s = [s.value for s in jointspeeds.joint_speeds]

    def Stop(self, deviceId=0, *, options):
        ARM.record("Stop", options)
        ARM.speeds_deg_s = [0.0] * 7
        ARM.stopped.set()

    def ApplyEmergencyStop(self, deviceId=0, *, options):
        ARM.record("ApplyEmergencyStop", options)
        ARM.active_state = 4

    def ClearFaults(self, deviceId=0, *, options):
        ARM.record("ClearFaults", options)
        ARM.active_state = 7

    def SendGripperCommand(self, grippercommand, deviceId=0, *, options):
        assert isinstance(grippercommand, GripperCommand)
        ARM.record("SendGripperCommand", options)
        ARM.gripper_command = grippercommand


class NS:
    def __init__(self, **kw):
        self.__dict__.update(kw)


class BaseCyclicClient:
    def __init__(self, router):
        assert isinstance(router, RouterClient)

    def RefreshFeedback(self, deviceId=0, *, options):
        ARM.record("RefreshFeedback", options)
        acts = [NS(position=p, velocity=v, torque=t, fault_bank_a=0, fault_bank_b=0)
                for p, v, t in zip(ARM.positions_deg, ARM.speeds_deg_s, ARM.torques)]
        acts[3].fault_bank_b = 0x4
        return NS(actuators=acts,
                  base=NS(active_state=ARM.active_state, fault_bank_a=0, fault_bank_b=0),
                  interconnect=NS(gripper_feedback=NS(
                      motor=[NS(position=ARM.gripper_percent)])))


def stand_in_api():
    base_pb2 = NS(JointSpeeds=JointSpeeds, ServoingModeInformation=ServoingModeInformation,
                  GripperCommand=GripperCommand, SINGLE_LEVEL_SERVOING=2, GRIPPER_POSITION=3)
    return NS(TCPTransport=TCPTransport, RouterClient=RouterClient,
              RouterClientSendOptions=RouterClientSendOptions, SessionManager=SessionManager,
              BaseClient=BaseClient, BaseCyclicClient=BaseCyclicClient, Base_pb2=base_pb2,
              Session_pb2=NS(CreateSessionInfo=CreateSessionInfo),
              KServerException=KServerException, KClientException=KServerException)


@pytest.fixture
def arm():
    global ARM
    ARM = StandInArm()
    return ARM


@pytest.fixture
def clock():
    return ManualClock(10.0)


@pytest.fixture
def backend(arm, clock):
    b = KortexBackend(KortexConfig(), Credentials("operator", "s3cret"), api=stand_in_api(),
                      clock=clock)
    b.connect()
    yield b
    b.close()


# --- tests ----------------------------------------------------------------------------

def test_connect_opens_a_short_timeout_session_in_single_level_servoing(backend, arm):
    assert arm.calls[0] == ("transport.connect", ("192.168.1.10", 10000))
    info = arm.session_info
    assert (info.username, info.password) == ("operator", "s3cret")
    assert info.session_inactivity_timeout == 2000
    assert info.connection_inactivity_timeout == 1000
    assert arm.servoing_mode == 2
    assert arm.names()[1:5] == ["CreateSession", "SetServoingMode", "GetActuatorCount", "Stop"]
    assert all(t <= 1000 for n, t in arm.calls if not n.startswith("transport"))


def test_joint_speeds_are_sent_in_degrees_per_second_for_all_joints(backend, arm):
    backend.send_joint_speeds([1.0, -0.5, 0, 0, 0.25, 0, -1.2])
    assert arm.speeds_deg_s == pytest.approx(
        [57.29578, -28.64789, 0, 0, 14.32394, 0, -68.75494], abs=1e-4)
    name, timeout = arm.calls[-1]
    assert name == "SendJointSpeedsCommand" and timeout == 100


def test_speeds_are_validated_before_anything_is_sent(backend, arm):
    n = len(arm.calls)
    with pytest.raises(KortexInvalidParameter):
        backend.send_joint_speeds([0.1] * 6)
    with pytest.raises(KortexInvalidParameter, match="joint_5"):
        backend.send_joint_speeds([0, 0, 0, 0, 1.3, 0, 0])    # 74.5 deg/s > 70
    assert len(arm.calls) == n


def test_feedback_is_converted_to_radians_and_wrapped(backend, arm):
    arm.speeds_deg_s = [0, 0, 0, 0, 0, 0, 0]
    backend.send_joint_speeds([0, 0, 0, 0, 0, 0, np.radians(30)])
    fb = backend.refresh_feedback()
    assert fb.q == pytest.approx(np.radians([-10, 10, -180, -60, 0, 45, 90]))
    assert fb.dq[6] == pytest.approx(np.radians(30))
    assert fb.tau == pytest.approx(arm.torques)
    assert fb.arm_state == ArmState.SERVOING_READY
    assert fb.actuator_fault_bank_b[3] == 0x4 and fb.in_fault
    assert fb.gripper_opening == pytest.approx(0.085 * 0.75)
    assert fb.t == 10.0


def test_kortex_error_codes_map_to_our_exceptions(backend, arm):
    arm.fail["SendJointSpeedsCommand"] = KServerException(3, 25)
    with pytest.raises(KortexEmergencyStopped) as info:
        backend.send_joint_speeds([0.1] * 7)
    assert (info.value.code, info.value.sub_code) == (3, 25)
    arm.fail["RefreshFeedback"] = KServerException(1, 130)
    with pytest.raises(KortexSessionError):
        backend.refresh_feedback()


def test_a_failed_command_is_followed_by_stop(backend, arm):
    backend.send_joint_speeds([0.2] * 7)
    arm.fail["SendJointSpeedsCommand"] = TimeoutError()
    with pytest.raises(KortexTimeout):
        backend.send_joint_speeds([0.3] * 7)
    assert arm.names()[-1] == "Stop" and arm.speeds_deg_s == [0.0] * 7


def test_close_stops_closes_the_session_and_disconnects_even_after_errors(arm, clock):
    b = KortexBackend(KortexConfig(), Credentials("u", "p"), api=stand_in_api(), clock=clock)
    b.connect()
    b.send_joint_speeds([0.2] * 7)
    arm.fail["Stop"] = KServerException(2, 131)
    b.close()
    assert arm.names()[-3:] == ["Stop", "CloseSession", "transport.disconnect"]
    b.close()                                   # idempotent
    assert arm.names()[-1] == "transport.disconnect"


def test_connect_failure_tears_the_session_down(arm, clock):
    arm.fail["SetServoingMode"] = KServerException(3, 75)
    b = KortexBackend(KortexConfig(), Credentials("u", "p"), api=stand_in_api(), clock=clock)
    with pytest.raises(Exception) as info:
        b.connect()
    assert type(info.value).__name__ == "KortexWrongServoingMode"
    assert arm.names()[-3:] == ["Stop", "CloseSession", "transport.disconnect"]


def test_an_arm_with_another_joint_count_is_refused(arm, clock):
    arm.actuator_count = 6
    b = KortexBackend(KortexConfig(), Credentials("u", "p"), api=stand_in_api(), clock=clock)
    with pytest.raises(KortexInvalidParameter, match="6 actuators"):
        b.connect()
    assert arm.names()[-1] == "transport.disconnect"


def test_deadman_sends_zeros_and_stop_when_the_loop_stalls(backend, arm, clock):
    backend.send_joint_speeds([0.2] * 7)
    clock.advance(0.05)
    assert not backend.deadman.check()          # within 100 ms: nothing happens
    clock.advance(0.06)
    assert backend.deadman.check()
    assert arm.names()[-2:] == ["SendJointSpeedsCommand", "Stop"]
    assert arm.speeds_deg_s == [0.0] * 7
    with pytest.raises(DeadmanTripped):
        backend.send_joint_speeds([0.2] * 7)    # the loop wakes up: told, not moved
    backend.stop()
    backend.send_joint_speeds([0.2] * 7)
    assert arm.speeds_deg_s[0] == pytest.approx(np.degrees(0.2))


def test_a_deadman_that_cannot_reach_the_arm_logs_the_stall_once(backend, arm, clock,
                                                                 caplog):
    backend.send_joint_speeds([0.2] * 7)
    clock.advance(0.2)
    for _ in range(5):                          # the link is down: every attempt fails
        arm.fail["SendJointSpeedsCommand"] = OSError("link down")
        arm.fail["Stop"] = OSError("link down")
        assert not backend.deadman.check()
    assert backend.deadman.stall_errors == 5
    stalls = [r for r in caplog.records if "kortex deadman" in r.getMessage()]
    assert len(stalls) == 1
    assert backend.deadman.check()              # the link is back: the stop gets through
    backend.stop()
    backend.send_joint_speeds([0.2] * 7)
    clock.advance(0.2)
    assert backend.deadman.check()              # a new stall is logged again
    assert len([r for r in caplog.records if "kortex deadman" in r.getMessage()]) == 2


def test_deadman_stays_quiet_when_the_arm_is_not_commanded_to_move(backend, arm, clock):
    backend.send_joint_speeds([0.0] * 7)
    clock.advance(5.0)
    assert not backend.deadman.check()


def test_deadman_thread_stops_the_arm_on_its_own(arm):
    b = KortexBackend(KortexConfig(deadman_timeout_s=0.05), Credentials("u", "p"),
                      api=stand_in_api())
    b.connect()
    try:
        arm.stopped.clear()
        b.send_joint_speeds([0.2] * 7)
        assert arm.stopped.wait(timeout=5.0)   # the loop "stalls": nobody sends again
        assert arm.speeds_deg_s == [0.0] * 7 and b.deadman.trips == 1
    finally:
        b.close()


def test_emergency_stop_and_clear_faults(backend, arm):
    backend.emergency_stop()
    assert backend.refresh_feedback().arm_state == ArmState.IN_FAULT
    backend.clear_faults()
    assert backend.refresh_feedback().arm_state == ArmState.SERVOING_READY
    assert [n for n in arm.names() if n in ("ApplyEmergencyStop", "ClearFaults")] == [
        "ApplyEmergencyStop", "ClearFaults"]


def test_gripper_opening_becomes_a_position_command(backend, arm):
    backend.send_gripper_opening(0.0085)
    cmd = arm.gripper_command
    assert cmd.mode == 3
    assert cmd.gripper.finger[0].finger_identifier == 1
    assert cmd.gripper.finger[0].value == pytest.approx(0.9)
    with pytest.raises(KortexInvalidParameter):
        backend.send_gripper_opening(0.2)


def test_missing_kortex_api_explains_how_to_install_it(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_kortex(name, *args, **kwargs):
        if name.startswith("kortex_api"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_kortex)
    with pytest.raises(ConfigError) as info:
        load_kortex_api()
    text = str(info.value)
    assert "protobuf==3.20" in text and "--no-deps" in text and "not on PyPI" in text
    assert INSTALL_HINT.splitlines()[0] in text


def test_calls_before_connect_are_refused(arm):
    b = KortexBackend(KortexConfig(), Credentials("u", "p"), api=stand_in_api())
    with pytest.raises(Exception, match="not connected"):
        b.refresh_feedback()
