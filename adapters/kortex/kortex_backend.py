"""KortexBackend: the real Gen3 through Kinova's ``kortex_api``, as a thin, guarded layer.

It does only what the API cannot: degrees <-> radians, Kortex exceptions -> ours, short
per-call timeouts (the API's default is 10 s, which would freeze a 30 Hz loop), ``Stop()``
on every way out, and our deadman (``deadman.py``) because speeds persist on the arm.

Session set-up follows Kinova's examples (kortex.md §1): ``TCPTransport`` on port 10000,
``RouterClient(transport, error_callback)``, ``transport.connect(ip, port)``,
``SessionManager(router).CreateSession(CreateSessionInfo)``, then ``BaseClient`` and
``BaseCyclicClient`` on the same router, SINGLE_LEVEL_SERVOING. Every call passes
``options=RouterClientSendOptions`` with ``timeout_ms`` set.

``kortex_api`` is imported only in ``connect()`` (or given as ``api=`` in tests), so this
module imports without Kinova's wheel.
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from handover.adapters.kortex.backend import (
    N_JOINTS, ArmState, Backend, ErrorCode, Feedback, KortexCommunicationError,
    KortexDisconnected, KortexInvalidParameter, KortexTimeout, DeadmanTripped,
    error_from_codes, validate_joint_speeds, wrap_angles,
)
from handover.adapters.kortex.config import Credentials, KortexConfig
from handover.adapters.kortex.deadman import Deadman
from handover.errors import ConfigError

__all__ = ["KortexBackend", "load_kortex_api", "INSTALL_HINT"]

log = logging.getLogger(__name__)

INSTALL_HINT = """\
the Kinova Kortex Python API (kortex_api) is not installed.
It is Kinova's wheel, not on PyPI. Its 2.6.0.post3 release pins protobuf 3.5.1, which
fails on Python >= 3.10, so install it the way Kinova advises (Kinova-kortex2_Gen3_G3L
issue #191):
    .venv/bin/pip install "protobuf==3.20.3" "deprecated==1.2.7"
    .venv/bin/pip install --no-deps ./kortex_api-2.6.0.post3-py3-none-any.whl
(the wheel is linked from Kinova's kortex repository readme; see docs/kortex.md).
Without the arm, use [kortex] backend = "fake" or "fake-remote"."""

_GRIPPER_FINGER_ID = 1


def load_kortex_api() -> SimpleNamespace:
    """Import the pieces of ``kortex_api`` this backend uses, or ``ConfigError`` with the
    install steps."""
    import collections
    import collections.abc
    # Kinova's own workaround: protobuf 3.x looks these names up in ``collections``,
    # where Python 3.10 removed them (their examples' utilities.py does the same).
    for name in ("MutableMapping", "MutableSequence"):
        if not hasattr(collections, name):
            setattr(collections, name, getattr(collections.abc, name))
    try:
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.messages import Base_pb2, Session_pb2
        from kortex_api.Exceptions.KServerException import KServerException
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
    except ImportError as exc:
        raise ConfigError(f"{INSTALL_HINT}\n(import failed: {exc})",
                          field="kortex.backend") from exc
    try:
        from kortex_api.Exceptions.KClientException import KClientException
    except ImportError:          # module path not confirmed for every release
        KClientException = KServerException
    return SimpleNamespace(
        TCPTransport=TCPTransport, RouterClient=RouterClient,
        RouterClientSendOptions=RouterClientSendOptions, SessionManager=SessionManager,
        BaseClient=BaseClient, BaseCyclicClient=BaseCyclicClient, Base_pb2=Base_pb2,
        Session_pb2=Session_pb2, KServerException=KServerException,
        KClientException=KClientException)


@dataclass
class _Link:
    transport: Any
    router: Any
    session: Any
    base: Any
    cyclic: Any


class KortexBackend(Backend):
    """The Gen3 over Kortex (see the module docstring)."""

    def __init__(self, config: KortexConfig, credentials: Credentials, *,
                 api: SimpleNamespace | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self._credentials = credentials
        self._api = api
        self._clock = clock
        self._link: _Link | None = None
        self._io = threading.Lock()
        self._deadman = Deadman(config.deadman_timeout_s, self._stop_from_deadman, clock=clock)
        self._stall_logged = False
        self.router_errors = 0
        self.last_router_error = ""

    @property
    def deadman(self) -> Deadman:
        return self._deadman

    # --- lifecycle -----------------------------------------------------------------------

    def connect(self) -> None:
        if self._link is not None:
            return
        api = self._api = self._api or load_kortex_api()
        cfg = self.config
        transport = api.TCPTransport()
        router = api.RouterClient(transport, self._on_router_error)
        link = _Link(transport, router, None, None, None)
        try:
            self._guarded(transport.connect, cfg.address, cfg.port, timeout_ms=None)
            info = api.Session_pb2.CreateSessionInfo()
            info.username = self._credentials.username
            info.password = self._credentials.password
            info.session_inactivity_timeout = cfg.session_inactivity_timeout_ms
            info.connection_inactivity_timeout = cfg.connection_inactivity_timeout_ms
            link.session = api.SessionManager(router)
            self._guarded(link.session.CreateSession, info, timeout_ms=cfg.setup_timeout_ms)
            link.base = api.BaseClient(router)
            link.cyclic = api.BaseCyclicClient(router)
            mode = api.Base_pb2.ServoingModeInformation()
            mode.servoing_mode = api.Base_pb2.SINGLE_LEVEL_SERVOING
            self._guarded(link.base.SetServoingMode, mode, timeout_ms=cfg.setup_timeout_ms)
            count = self._guarded(link.base.GetActuatorCount,
                                  timeout_ms=cfg.setup_timeout_ms).count
            if count != N_JOINTS:
                raise KortexInvalidParameter(
                    f"the arm at {cfg.address} has {count} actuators; this profile drives "
                    f"a {N_JOINTS}-DoF Gen3", field="actuator_count", value=count,
                    allowed=str(N_JOINTS))
            self._guarded(link.base.Stop, timeout_ms=cfg.setup_timeout_ms)
        except BaseException:
            self._teardown(link)
            raise
        self._link = link
        self._deadman.start()
        atexit.register(self.close)

    def close(self) -> None:
        link, self._link = self._link, None
        self._deadman.close()
        atexit.unregister(self.close)
        if link is not None:
            self._teardown(link)

    def _teardown(self, link: _Link) -> None:
        """Stop, close the session, disconnect: each step tried even if one before failed."""
        timeout = self.config.setup_timeout_ms
        steps = []
        if link.base is not None:
            steps.append(("Stop", lambda: self._guarded(link.base.Stop, timeout_ms=timeout)))
        if link.session is not None:
            steps.append(("CloseSession", lambda: self._guarded(
                link.session.CloseSession, timeout_ms=timeout)))
        steps.append(("disconnect", lambda: self._guarded(link.transport.disconnect,
                                                          timeout_ms=None)))
        for name, step in steps:
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - shutdown goes on; the cause is logged
                log.warning("kortex %s during shutdown failed: %s", name, exc)

    # --- cycle calls ---------------------------------------------------------------------

    def refresh_feedback(self) -> Feedback:
        link = self._require_link("RefreshFeedback")
        fb = self._guarded(link.cyclic.RefreshFeedback)
        acts = fb.actuators
        if len(acts) != N_JOINTS:
            raise KortexCommunicationError(
                f"feedback has {len(acts)} actuators, expected {N_JOINTS}")
        q = wrap_angles(np.radians([a.position for a in acts]))
        dq = np.radians([a.velocity for a in acts])
        tau = np.array([a.torque for a in acts], dtype=float)
        return Feedback(
            t=self._clock(), q=q, dq=dq, tau=tau, arm_state=_arm_state(fb.base.active_state),
            base_fault_bank_a=int(fb.base.fault_bank_a),
            base_fault_bank_b=int(fb.base.fault_bank_b),
            actuator_fault_bank_a=tuple(int(a.fault_bank_a) for a in acts),
            actuator_fault_bank_b=tuple(int(a.fault_bank_b) for a in acts),
            gripper_opening=self._gripper_opening(fb))

    def send_joint_speeds(self, dq) -> None:
        speeds = validate_joint_speeds(dq)
        if self._deadman.tripped:
            raise DeadmanTripped(
                f"the deadman stopped the arm after {self._deadman.timeout_s * 1e3:.0f} ms "
                "without a command; call stop() before moving again")
        link = self._require_link("SendJointSpeedsCommand")
        msg = self._api.Base_pb2.JointSpeeds()
        for i, v in enumerate(speeds):
            js = msg.joint_speeds.add()
            js.joint_identifier = i
            js.value = math.degrees(v)
            js.duration = 0
        try:
            self._guarded(link.base.SendJointSpeedsCommand, msg)
        except BaseException:
            # The previous speeds are still running on the arm: stop it before reporting.
            self._best_effort_stop(link)
            raise
        self._deadman.kick(moving=bool(np.any(speeds != 0.0)))

    def stop(self) -> None:
        link = self._require_link("Stop")
        self._guarded(link.base.Stop)
        self._deadman.kick(moving=False)
        self._deadman.acknowledge()

    def emergency_stop(self) -> None:
        link = self._require_link("ApplyEmergencyStop")
        self._guarded(link.base.ApplyEmergencyStop)
        self._deadman.kick(moving=False)

    def clear_faults(self) -> None:
        link = self._require_link("ClearFaults")
        self._guarded(link.base.ClearFaults, timeout_ms=self.config.setup_timeout_ms)

    def send_gripper_opening(self, opening_m: float) -> None:
        cfg = self.config
        if cfg.tool == "none":
            raise KortexInvalidParameter("this profile has no gripper ([kortex] tool = 'none')",
                                         field="kortex.tool", value="none")
        if not (math.isfinite(opening_m) and 0.0 <= opening_m <= cfg.gripper_stroke_m):
            raise KortexInvalidParameter(
                f"gripper opening {opening_m} m is outside 0 <= w <= {cfg.gripper_stroke_m}",
                field="opening_m", value=opening_m, allowed=f"[0, {cfg.gripper_stroke_m}]")
        link = self._require_link("SendGripperCommand")
        cmd = self._api.Base_pb2.GripperCommand()
        cmd.mode = self._api.Base_pb2.GRIPPER_POSITION
        finger = cmd.gripper.finger.add()
        finger.finger_identifier = _GRIPPER_FINGER_ID
        finger.value = 1.0 - opening_m / cfg.gripper_stroke_m      # Kortex: 0 open, 1 closed
        self._guarded(link.base.SendGripperCommand, cmd)

    # --- internals -----------------------------------------------------------------------

    def _require_link(self, what: str) -> _Link:
        if self._link is None:
            raise KortexDisconnected(f"{what}: not connected (call connect() first)")
        return self._link

    def _options(self, timeout_ms: int):
        opts = self._api.RouterClientSendOptions()
        opts.timeout_ms = int(timeout_ms)
        return opts

    def _guarded(self, fn, *args, timeout_ms: int | None | str = "call"):
        """Call one API function under the I/O lock with a short timeout; map errors.

        ``timeout_ms=None`` is for transport methods, which take no options.
        """
        if timeout_ms == "call":
            timeout_ms = self.config.call_timeout_ms
        kwargs = {} if timeout_ms is None else {"options": self._options(timeout_ms)}
        api = self._api
        with self._io:
            try:
                return fn(*args, **kwargs)
            except (api.KServerException, api.KClientException) as exc:
                raise _map_kortex_exception(exc, fn) from exc
            except TimeoutError as exc:
                raise KortexTimeout(f"{_name(fn)}: no answer within {timeout_ms} ms") from exc
            except (ConnectionError, OSError) as exc:
                raise KortexDisconnected(f"{_name(fn)}: {exc}") from exc

    def _best_effort_stop(self, link: _Link) -> None:
        try:
            self._guarded(link.base.Stop)
            self._deadman.kick(moving=False)
        except Exception as exc:  # noqa: BLE001 - the deadman keeps trying
            log.error("kortex Stop after a failed command also failed: %s", exc)

    def _stop_from_deadman(self) -> None:
        """Zero speeds and Stop. The deadman retries every quarter timeout until they get
        through (over a lost link, until the link is replaced), so the stall is logged
        once, not on every attempt."""
        link = self._link
        if link is None:
            return
        zeros = self._api.Base_pb2.JointSpeeds()
        for i in range(N_JOINTS):
            js = zeros.joint_speeds.add()
            js.joint_identifier = i
            js.value = 0.0
            js.duration = 0
        if not self._stall_logged:
            log.error("kortex deadman: no command for %.0f ms while moving; stopping the "
                      "arm", self._deadman.timeout_s * 1e3)
            self._stall_logged = True
        try:
            self._guarded(link.base.SendJointSpeedsCommand, zeros)
        finally:
            self._guarded(link.base.Stop)
        self._stall_logged = False

    def _on_router_error(self, exc) -> None:
        """RouterClient's transport-fault callback (runs on the API's thread)."""
        self.router_errors += 1
        self.last_router_error = _safe_str(exc)

    def _gripper_opening(self, fb) -> float | None:
        if self.config.tool == "none":
            return None
        motors = fb.interconnect.gripper_feedback.motor
        if len(motors) == 0:
            return None
        closed_fraction = float(motors[0].position) / 100.0     # percent, 0 = open
        return self.config.gripper_stroke_m * (1.0 - closed_fraction)


def _arm_state(value: int) -> ArmState:
    try:
        return ArmState(int(value))
    except ValueError:
        return ArmState.UNSPECIFIED


def _name(fn) -> str:
    return getattr(fn, "__name__", repr(fn))


def _safe_str(exc) -> str:
    # Kinova's error example guards str(ex): some releases raise from __str__.
    try:
        return str(exc)
    except Exception:  # noqa: BLE001
        return type(exc).__name__


def _map_kortex_exception(exc, fn) -> Exception:
    try:
        code, sub = int(exc.get_error_code()), int(exc.get_error_sub_code())
    except Exception:  # noqa: BLE001 - a client exception without codes
        code, sub = int(ErrorCode.PROTOCOL_CLIENT), 0
    return error_from_codes(code, sub, f"{_name(fn)}: {_safe_str(exc)}")
