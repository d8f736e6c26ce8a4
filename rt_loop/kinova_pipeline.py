"""The Kinova Gen3 tick at ~30 Hz: feedback, PD + SSA, joint speeds, through the Kortex backend.

The cycle itself is ``handover.adapters.kortex.control_path.KinovaControlPath`` (feedback
round trip -> ``KinovaTick``: PD -> d(q, E) -> SSA on the acceleration -> joint speeds
-> command round trip); this pipeline maps the supervisor's modes onto it:

- TRACK with a goal and fresh human data: PD toward the goal at the goal's speed scale
  (a contact goal comes capped by ``safety.contact_speed_scale``), SSA with the human
  state extrapolated to the cycle (``HumanFeed``);
- TRACK without a goal, HOLD (protective stop, STOP) and SHUTDOWN: the PD goal is the
  measured position, so only the damping acts and the arm comes to rest where it is;
- ESTOP: the arm's own emergency stop (it halts and latches a fault); ``reset`` clears it.

A lost Kortex link (``CycleResult.LINK_LOST``) is one ERROR, so the supervisor latches
FAULT with the reason; after that the pipeline holds quietly, calling nothing, with the
arm's state unknown (never ``at_rest``): an ERROR every tick would end the loop, and the
daemon with it, within its error budget, leaving nobody to stop the arm once it can be
reached again. Meanwhile ``LinkRestorer`` tries a new link every
``[kortex] reconnect_interval_s`` on its own thread (an attempt can block far longer than
a tick); its first command is a Stop, and the tick adopts the link once it is up. The
FAULT stays latched: ``reset`` enables motion again, and is refused, with what the
attempts met, while the arm cannot be reached.

Contact mode (``inputs.contact``, a delivery to the hand): SSA leaves out the pairs with
the goal's contact capsules (``TickInput.contact``) and keeps the whole robot off the
rest of the body; ``ContactMonitor`` measures every pair at the measured position after
each cycle (the full minimum, the tool-to-contact distance, the distance over every
other pair).

Joint speeds persist on the arm until replaced, so the backend's deadman (and ``finish``,
which always ends with Stop) cover a loop that stops calling.

The gripper (Robotiq 2F-85): a request goes out after the cycle's joint speeds as a finger
opening (closed 0 m, open the profile's ``gripper_stroke_m``). Its state is read from the
finger opening in the arm's feedback: confirmed once the fingers are within
``_GRIPPER_TOLERANCE_M`` of the target, or, closing on an object, once they moved toward
it and then stood still for ``_GRIPPER_STALL_CYCLES`` cycles.
"""

from __future__ import annotations

import logging

import numpy as np

from handover.adapters.kortex.backend import (Backend, Feedback, KortexCommunicationError,
                                              KortexRobotError)
from handover.adapters.kortex.config import KortexConfig, resolve_credentials
from handover.adapters.kortex.control_path import (UNANSWERED_CYCLES_LOST, CycleResult,
                                                  KinovaControlPath)
from handover.adapters.kortex.relink import LinkRestorer
from handover.control.pipeline import KinovaTick
from handover.control.ssa import SSAParams
from handover.errors import ConfigError
from handover.rt_loop.bridge import GripperState
from handover.rt_loop.contact import ContactMonitor
from handover.rt_loop.human_feed import HumanFeed
from handover.rt_loop.pipeline import Mode, Pipeline, Result, TickInputs, TickOutputs
from handover.rt_loop.separation import SeparationSpeed

__all__ = ["KinovaPipeline", "make_backend"]

log = logging.getLogger(__name__)

_REST_SPEED = 1e-3   # rad/s: the fake (and the arm) zero speeds below this
_GRIPPER_TOLERANCE_M = 0.002
_GRIPPER_STALL_M = 0.0002     # less finger travel than this per cycle is standing still
_GRIPPER_STALL_CYCLES = 3


class _FeedbackTap:
    """The backend as the control path sees it, keeping the last feedback it returned.

    The control path takes only joints from each feedback; the finger opening arrives in
    the same round trip, and this keeps it for the pipeline without a second call.
    """

    def __init__(self, backend: Backend) -> None:
        self._backend = backend
        self.last: Feedback | None = None

    def refresh_feedback(self) -> Feedback:
        self.last = self._backend.refresh_feedback()
        return self.last

    def __getattr__(self, name: str):
        return getattr(self._backend, name)


class _GripperWatch:
    """Target opening -> the ``GripperState`` the finger feedback confirms."""

    def __init__(self, stroke_m: float) -> None:
        self.stroke_m = stroke_m
        self.close: bool | None = None
        self._start = 0.0
        self._previous: float | None = None
        self._still = 0
        self.state = GripperState.UNKNOWN

    @property
    def target_m(self) -> float:
        return 0.0 if self.close else self.stroke_m

    def command(self, close: bool, opening: float | None) -> None:
        self.close = close
        # without feedback yet, assume the fingers at the other end of the stroke
        self._start = opening if opening is not None else (self.stroke_m if close else 0.0)
        self._previous = opening
        self._still = 0

    def observe(self, opening: float | None) -> GripperState:
        if opening is None:
            return self.state
        if self.close is None:            # never commanded: say what the fingers show
            if opening <= _GRIPPER_TOLERANCE_M:
                self.state = GripperState.CLOSED
            elif opening >= self.stroke_m - _GRIPPER_TOLERANCE_M:
                self.state = GripperState.OPEN
            return self.state
        moved = abs(opening - self._start) >= 10 * _GRIPPER_STALL_M
        still = self._previous is not None and abs(opening - self._previous) < _GRIPPER_STALL_M
        self._still = self._still + 1 if still else 0
        self._previous = opening
        if abs(opening - self.target_m) <= _GRIPPER_TOLERANCE_M or (
                moved and self._still >= _GRIPPER_STALL_CYCLES):
            self.state = GripperState.CLOSED if self.close else GripperState.OPEN
        else:
            self.state = GripperState.UNKNOWN
        return self.state


def make_backend(config: KortexConfig) -> Backend:
    """The backend the ``[kortex]`` section names: the real arm, the in-process fake, or
    the fake served by ``handover sim-robot kinova``."""
    if config.backend == "fake":
        from handover.adapters.kortex.fake import FakeGen3
        return FakeGen3()
    if config.backend == "fake-remote":
        from handover.adapters.kortex.fake_server import RemoteFakeBackend
        return RemoteFakeBackend(config.address, config.port,
                                 call_timeout_s=config.call_timeout_ms / 1000.0,
                                 deadman_timeout_s=config.deadman_timeout_s)
    from handover.adapters.kortex.kortex_backend import KortexBackend
    return KortexBackend(config, resolve_credentials(config))


class KinovaPipeline(Pipeline):
    """Kinova Gen3 7-DoF over Kortex joint speeds: see the module docstring."""

    # A timeout whose Stop got through, then the cycles without an answer that take the
    # link as lost, are ERROR ticks in a row; the loop must not end (and the daemon with
    # it) before the link is taken as lost and the relink can stop the arm.
    min_error_ticks = UNANSWERED_CYCLES_LOST + 3

    def __init__(self, model, backend: Backend, *, config: KortexConfig, tracking, safety,
                 human_max_age_s: float = 0.2) -> None:
        self.nq = model.nq
        params = SSAParams(margin=safety.margin_m, k=safety.k1, eta=safety.eta,
                           slack_weight=safety.slack_weight, max_pairs=safety.max_constraints,
                           candidates=max(6, safety.max_constraints))
        self._tap = _FeedbackTap(backend)
        self.path = KinovaControlPath(model, self._tap, config=config, ssa=params,
                                      kp=tracking.kp, kd=tracking.kd)
        self.backend = backend
        self.relink = LinkRestorer(self.path.open_new_link, config.reconnect_interval_s,
                                   abandon=self.path.deactivate)
        # an attempt in flight at shutdown is waited for this long; one that takes longer
        # closes its own link (``abandon``), so the backend is never closed under it
        self._relink_wait_s = 2 * config.setup_timeout_ms / 1000.0
        self.gripper = _GripperWatch(config.gripper_stroke_m)
        self._gripper_request: bool | None = None
        self.tracking = tracking
        self.human = HumanFeed(human_max_age_s, KinovaTick.HUMAN_ESTIMATE,
                               noise_sigmas=safety.human_noise_sigmas,
                               noise_max_m=safety.human_noise_max_m)
        self.contact = ContactMonitor(model)
        self.separation = SeparationSpeed.from_safety(safety)
        self._exempt: np.ndarray | None = None
        self.outputs = TickOutputs(self.nq)
        self._estopped = False
        self._estop_sent = False
        self._link_reported = False
        self._activated = False
        self._finished = False
        self._result = CycleResult.OK
        self._continuous = np.asarray(model.continuous, dtype=bool)
        self._goal_q = np.zeros(self.nq)
        self._goal_active = False

    @classmethod
    def from_profile(cls, profile, model) -> KinovaPipeline:
        config: KortexConfig | None = profile.kortex
        if config is None:
            raise ConfigError("the Kinova rt loop needs a [kortex] section", field="kortex")
        return cls(model, make_backend(config), config=config, tracking=profile.tracking,
                   safety=profile.safety, human_max_age_s=profile.rt.human_max_age_s)

    # -- lifecycle ---------------------------------------------------------------------
    def activate(self) -> None:
        self.path.activate()
        self._activated = True
        self._publish()

    def finish(self) -> None:
        """Stop (speeds persist otherwise) and close the backend; once, and only if the
        arm was ever activated. A reconnect attempt in flight is waited for first, and
        if it outlasts the wait it closes the link it may still get itself."""
        if self._activated and not self._finished:
            self._finished = True
            if not self.relink.close(self._relink_wait_s):
                log.error("kortex reconnect attempt still running after %.1f s; it will "
                          "stop the arm and close the link if it gets one",
                          self._relink_wait_s)
                return
            self._adopt_restored_link()
            self.path.deactivate()

    def reset(self) -> str | None:
        if not self._adopt_restored_link():
            self.relink.start()              # a no-op while the attempts run
            return f"the arm cannot be reached: {self.relink.status()}"
        try:
            self.backend.clear_faults()
        except (KortexCommunicationError, KortexRobotError) as exc:
            return f"the arm did not clear its faults: {type(exc).__name__}: {exc}"
        self._estopped = self._estop_sent = False
        return None

    def _adopt_restored_link(self) -> bool:
        """Take the link ``relink`` brought back, if any; True while the link is up."""
        if not self.path.link_up:
            feedback = self.relink.take()
            if feedback is not None:
                self.path.adopt_link(feedback)
                self._link_reported = False
        return self.path.link_up

    # -- the tick ----------------------------------------------------------------------
    def read(self, t: float, period: float) -> Result:
        out = self.outputs
        out.replied = False
        self._adopt_restored_link()
        self._result = self.path.read()
        if self._result == CycleResult.LINK_LOST:
            return self._link_lost()
        if self._result == CycleResult.FAULT and self._estopped:
            return Result.OK                 # our own e-stop: the latched fault is expected
        if self._result in (CycleResult.FAULT, CycleResult.ERROR):
            out.fault_code = int(self._result)
            out.fault_text = self.path.report.error_text
            return Result.ERROR
        return Result.OK

    def update(self, t: float, period: float, inputs: TickInputs) -> Result:
        if inputs.human_new:
            self.human.take(inputs, inputs.human_t_capture)
        self._goal_active = inputs.goal_active
        self._goal_q[:] = inputs.goal_q
        self._exempt = inputs.human_contact[:inputs.human_n] if inputs.contact else None
        if inputs.gripper_new:
            self._gripper_request = inputs.gripper_close
        if inputs.mode == Mode.ESTOP:
            self._estopped = True
            sent = self._send_estop()
            self._publish()
            return Result.OK if sent else Result.ERROR
        if self._result not in (CycleResult.OK, CycleResult.OVERRUN):
            return Result.OK
        fresh = self.human.state_at(t)
        self.path.human = self.human.state
        self.path.contact = self._exempt
        track = inputs.mode == Mode.TRACK and inputs.goal_active and fresh
        if track:     # the goal's speed scale (the daemon caps contact goals with it),
            # lowered near the person (speed and separation, from the filter's last pairs)
            rep = self.path.report           # the last command: joint speed, acceleration
            self.path.update(inputs.goal_q, min(inputs.speed_scale, self.separation.scale(
                self.path.tick.pairs, self.path.tick.limits.v_max, rep.dq_command, rep.u)))
        else:
            self.path.update(None)
        return Result.OK

    def write(self, t: float, period: float) -> Result:
        out = self.outputs
        if self._estopped or self._result == CycleResult.LINK_LOST:
            return Result.OK
        result = self.path.write()
        self._publish()
        rep = self.path.report
        if result == CycleResult.LINK_LOST:
            return self._link_lost()
        if result == CycleResult.ERROR:
            out.fault_code = int(result)
            out.fault_text = rep.error_text
            return Result.ERROR
        if self._gripper_request is not None and not self._send_gripper():
            return Result.ERROR
        out.replied = True
        out.status_to_command_s = rep.cycle_s
        out.missed_replies = self.path.overruns
        return Result.OK

    def _send_estop(self) -> bool:
        """The arm's own e-stop, once per ESTOP; over a lost link, once a new link is up
        (its Stop has halted the arm by then). False if the arm refused it or did not
        answer: a Stop is tried instead, the cause is the tick's fault, and the e-stop
        is tried again on the next tick."""
        if self._estop_sent or not self.path.link_up:
            return True
        try:
            self.backend.emergency_stop()
        except (KortexCommunicationError, KortexRobotError) as exc:
            self.outputs.fault_code = int(CycleResult.ERROR)
            self.outputs.fault_text = (f"the arm's emergency stop failed: "
                                       f"{type(exc).__name__}: {exc}; {self._try_stop()}")
            return False
        self._estop_sent = True
        return True

    def _try_stop(self) -> str:
        try:
            self.backend.stop()
        except (KortexCommunicationError, KortexRobotError) as exc:
            return f"stop failed too: {type(exc).__name__}: {exc}"
        return "stopped instead"

    def _link_lost(self) -> Result:
        """ERROR on the tick the link is lost (the supervisor latches FAULT with the
        reason) and the reconnect attempts start; OK on every tick after it until a new
        link is adopted."""
        self._publish()
        if self._link_reported:
            return Result.OK
        self._link_reported = True
        self.relink.start()
        self.outputs.fault_code = int(CycleResult.LINK_LOST)
        self.outputs.fault_text = self.path.report.error_text
        return Result.ERROR

    def _send_gripper(self) -> bool:
        close, self._gripper_request = self._gripper_request, None
        opening = self._tap.last.gripper_opening if self._tap.last is not None else None
        self.gripper.command(close, opening)
        try:
            self.backend.send_gripper_opening(self.gripper.target_m)
        except (KortexCommunicationError, KortexRobotError) as exc:
            self.outputs.fault_code = int(CycleResult.ERROR)
            self.outputs.fault_text = f"gripper: {type(exc).__name__}: {exc}"
            return False
        return True

    def _publish(self) -> None:
        rep, out = self.path.report, self.outputs
        if self._tap.last is not None:
            out.gripper = int(self.gripper.observe(self._tap.last.gripper_opening))
        out.q[:] = rep.q
        out.dq[:] = rep.dq_measured
        out.ddq[:] = rep.u
        out.min_distance = rep.min_distance
        out.active_constraints = rep.active_constraints
        state = self.human.state
        if self._exempt is not None and len(state) == len(self._exempt):
            # to the person as perceived: the filter's growth is not the person's body
            self.contact.measure(rep.q, state.segments, state.radii - state.growth,
                                 self._exempt, out)
        else:
            self.contact.outside(out)
        out.reachable = self.path.link_up
        out.at_rest = bool(self.path.link_up
                           and np.max(np.abs(rep.dq_measured)) < _REST_SPEED
                           and (self._estopped or np.max(np.abs(rep.dq_command)) < _REST_SPEED))
        error = rep.q - self._goal_q
        c = self._continuous
        error[c] = (error[c] + np.pi) % (2.0 * np.pi) - np.pi
        out.goal_reached = bool(self._goal_active and out.at_rest
                                and np.max(np.abs(error)) <= self.tracking.goal_tolerance_rad)
