"""The Kinova Gen3 tick at ~30 Hz: feedback, PD + SSA, joint speeds, through the Kortex backend.

The cycle itself is ``handover.adapters.kortex.control_path.KinovaControlPath`` (feedback
round trip -> ``KinovaTick``: PD -> d(q, E) -> SSA on the acceleration -> joint speeds
-> command round trip); this pipeline maps the supervisor's modes onto it:

- TRACK with a goal and fresh human data: PD toward the goal, SSA with the human state
  extrapolated to the cycle (``HumanFeed``);
- TRACK without a goal, HOLD (protective stop, STOP) and SHUTDOWN: the PD goal is the
  measured position, so only the damping acts and the arm comes to rest where it is;
- ESTOP: the arm's own emergency stop (it halts and latches a fault); ``reset`` clears it.

Joint speeds persist on the arm until replaced, so the backend's deadman (and ``finish``,
which always ends with Stop) cover a loop that stops calling.
"""

from __future__ import annotations

import numpy as np

from handover.adapters.kortex.backend import Backend, KortexCommunicationError, KortexRobotError
from handover.adapters.kortex.config import KortexConfig, resolve_credentials
from handover.adapters.kortex.control_path import CycleResult, KinovaControlPath
from handover.control.ssa import SSAParams
from handover.errors import ConfigError
from handover.rt_loop.human_feed import HumanFeed
from handover.rt_loop.pipeline import Mode, Pipeline, Result, TickInputs, TickOutputs

__all__ = ["KinovaPipeline", "make_backend"]

_REST_SPEED = 1e-3   # rad/s: the fake (and the arm) zero speeds below this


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

    def __init__(self, model, backend: Backend, *, config: KortexConfig, tracking, safety,
                 human_max_age_s: float = 0.2) -> None:
        self.nq = model.nq
        params = SSAParams(margin=safety.margin_m, k=safety.k1, eta=safety.eta,
                           slack_weight=safety.slack_weight, max_pairs=safety.max_constraints,
                           candidates=max(6, safety.max_constraints))
        self.path = KinovaControlPath(model, backend, config=config, ssa=params,
                                      kp=tracking.kp, kd=tracking.kd)
        self.backend = backend
        self.tracking = tracking
        self.human = HumanFeed(human_max_age_s)
        self.outputs = TickOutputs(self.nq)
        self._estopped = False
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
        arm was ever activated."""
        if self._activated and not self._finished:
            self._finished = True
            self.path.deactivate()

    def reset(self) -> bool:
        try:
            self.backend.clear_faults()
        except (KortexCommunicationError, KortexRobotError):
            return False
        self._estopped = False
        return True

    # -- the tick ----------------------------------------------------------------------
    def read(self, t: float, period: float) -> Result:
        out = self.outputs
        out.replied = False
        self._result = self.path.read()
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
        if inputs.mode == Mode.ESTOP:
            if not self._estopped:
                self.backend.emergency_stop()
                self._estopped = True
            self._publish()
            return Result.OK
        if self._result not in (CycleResult.OK, CycleResult.OVERRUN):
            return Result.OK
        fresh = self.human.state_at(t)
        self.path.human = self.human.state
        track = inputs.mode == Mode.TRACK and inputs.goal_active and fresh
        self.path.update(inputs.goal_q if track else None)
        return Result.OK

    def write(self, t: float, period: float) -> Result:
        out = self.outputs
        if self._estopped:
            return Result.OK
        result = self.path.write()
        self._publish()
        rep = self.path.report
        if result == CycleResult.ERROR:
            out.fault_code = int(result)
            out.fault_text = rep.error_text
            return Result.ERROR
        out.replied = True
        out.status_to_command_s = rep.cycle_s
        out.missed_replies = self.path.overruns
        return Result.OK

    def _publish(self) -> None:
        rep, out = self.path.report, self.outputs
        out.q[:] = rep.q
        out.dq[:] = rep.dq_measured
        out.ddq[:] = rep.u
        out.min_distance = rep.min_distance
        out.active_constraints = rep.active_constraints
        out.at_rest = bool(np.max(np.abs(rep.dq_measured)) < _REST_SPEED
                           and (self._estopped or np.max(np.abs(rep.dq_command)) < _REST_SPEED))
        error = rep.q - self._goal_q
        c = self._continuous
        error[c] = (error[c] + np.pi) % (2.0 * np.pi) - np.pi
        out.goal_reached = bool(self._goal_active and out.at_rest
                                and np.max(np.abs(error)) <= self.tracking.goal_tolerance_rad)
