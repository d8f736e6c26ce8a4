"""The FANUC tick at 1 kHz: Stream Motion status in, JPC + JSSA, the command out in the same tick.

Every tick (1 ms):
- ``read``: drain the Stream Motion socket without blocking (``StreamMotionClient.poll``);
  an alarm (SYSRDY cleared) is ERROR, the end of the robot's program (READY cleared) is
  DEACTIVATE;
- ``update``: when a status packet came in, one 8 ms control step per unanswered status:
  ``control.pipeline.FanucTick`` (JPC -> d(q, E) -> JSSA on the jerk -> next state) while
  tracking, or a braking jerk when the supervisor says HOLD / ESTOP / SHUTDOWN or there
  is no goal; on the other ticks the distance monitor runs at the commanded state with
  the newest human capsules (one FK pass, ``robot_human_distance``);
- ``write``: the command answering that status leaves in the same tick.

The goal's speed scale is lowered further near the person (``SeparationSpeed``: speed
and separation, so that the arm can stop before the margin on every pair the filter
guards). In contact mode the filter's jerk box stays at the goal's own cap (0.2 for a
delivery) while the planner is slowed: a person leaning in over the delivery came on at
0.35 m/s, and the arm's retreat, held to the separation's floor of 0.1, was slower.
Outside contact mode the filter's box is the slowed planner's: a box at the full limits
flung the arm at 4.6 rad/s beside the person (docs/reliability.md).

Contact mode (``inputs.contact``, a delivery to the hand): FanucTick's JSSA leaves out
the pairs with the goal's contact capsules (``TickInput.contact``) and keeps the whole
robot off the rest of the body; after
every update ``ContactMonitor`` measures, at the commanded state, every pair: the full
minimum, the tool-to-contact distance and the distance over every other pair.

The gripper is a digital output (``gripper_io_*``) carried by every command from the one
after the request on (``StreamMotionClient.set_gripper``). Its state is what the robot
confirms: where the status's I/O read-back (``read_io_*``) covers the gripper point, the
bit the controller reports; otherwise the requested level once a status newer than the
first command carrying it arrived (the controller took that command in: it executes
commands in sequence order, and it would have alarmed on a lost one).

As in the lab's controller the commanded state is integrated here, not read back from
the robot (its reported joints lag the commands by the servo delay): the robot's
checks are on the commanded positions, and the JPC always starts from them.

The command bounds: the client refuses any command whose finite-difference velocity,
acceleration or jerk exceeds its own bounds or ``table_fraction`` of the controller's
tables, per FANUC axis, where J3 is the forearm angle q3 - q2. The tracking limits are
therefore derived from those (``command_limits``) so that the JPC and the brake can never
produce a command the client would refuse; bounds go *inside* the planner and the safety
projection, nothing is clipped after them.
"""

from __future__ import annotations

import sys

import numpy as np

from handover.adapters.fanuc.client import StreamMotionClient
from handover.adapters.fanuc.config import FanucConfig
from handover.control.integrator import integrate_jerk
from handover.control.joint_bounds import JerkBox, JointLimits
from handover.control.jpc import BrakingProfile, JPCInput, JPCOutput, MinNormJPC, RuckigJPC
from handover.control.jssa import JSSAParams
from handover.control.pipeline import FanucTick, TickInput, TickOutput
from handover.control.safe_set import SafetyResult
from handover.errors import ConfigError
from handover.models import HumanCapsules, robot_human_distance
from handover.rt_loop.bridge import GripperState
from handover.rt_loop.contact import ContactMonitor
from handover.rt_loop.human_feed import HumanFeed
from handover.rt_loop.pipeline import Mode, Pipeline, Result, TickInputs, TickOutputs
from handover.rt_loop.separation import SeparationSpeed
from handover.rt_loop.step_trace import StepTrace

__all__ = ["FanucPipeline", "command_limits"]

# Positions go out as float32 degrees: rounding adds finite-difference noise of a few
# tens of deg/s^3 to the jerk the controller sees; keep this much of each bound in reserve.
_RESERVE = np.array([0.97, 0.95, 0.9])
_REST_VELOCITY = 1e-5       # rad/s
_REST_ACCELERATION = 1e-4   # rad/s^2
_J2, _J3 = 1, 2             # URDF indices of the coupled pair (J3_fanuc = q3 - q2)
_MAX_CATCH_UP = 10          # $PKT_STACK: more unanswered cycles than this cannot be saved


def command_limits(client: StreamMotionClient, robot) -> JointLimits:
    """URDF-space v/a/j limits under which every command passes the client's checks.

    The client's bounds (own bounds, and ``table_fraction`` x the lowest entry of the
    controller's tables over every speed stage) are per FANUC axis. For the coupled
    axis J3_fanuc = q3 - q2, |rate(J3_fanuc)| <= |rate(q2)| + |rate(q3)|, so when the
    q2 and q3 budgets would together exceed J3_fanuc's, both are scaled down in
    proportion. Each result is also capped by the robot model's own limits.
    """
    cfg = client.config
    own = np.deg2rad(client._own)  # noqa: SLF001 - the client's configured bounds (3, axes)
    bounds = own
    if client.tables is not None:
        table = client.tables.lowest_up_to(2.0 * client.tables.vmax_mm_s, cfg.payload_fraction)
        bounds = np.minimum(own, np.deg2rad(table[:, :cfg.axes]) * cfg.table_fraction)
    model = np.array([robot.v_max, robot.a_max, robot.j_max])
    urdf = np.minimum(bounds, model)
    budget = bounds[:, _J3]
    pair = urdf[:, _J2] + urdf[:, _J3]
    scale = np.where(pair > budget, budget / pair, 1.0)
    urdf[:, _J2] *= scale
    urdf[:, _J3] *= scale
    urdf *= _RESERVE[:, None]
    lower = np.maximum(robot.q_lower, cfg.joint_lower_rad)
    upper = np.minimum(robot.q_upper, cfg.joint_upper_rad)
    return JointLimits(q_lower=lower, q_upper=upper, v_max=urdf[0], a_max=urdf[1],
                       j_max=urdf[2])


def _read_back_bit(cfg: FanucConfig) -> int | None:
    """The bit of the status's I/O value that reports the gripper output, if any."""
    offset = cfg.gripper_io_index - cfg.read_io_index
    if cfg.read_io_type != cfg.gripper_io_type or not 0 <= offset < 16:
        return None
    bit = 1 << offset
    return bit if cfg.read_io_mask & bit else None


class FanucPipeline(Pipeline):
    """FANUC LR Mate 200iD/7L over Stream Motion: see the module docstring."""

    def __init__(self, model, client: StreamMotionClient, *, tracking, safety,
                 human_max_age_s: float = 0.2) -> None:
        self.model = model
        self.nq = model.nq
        self.client = client
        self.tracking = tracking
        self.jssa_params = JSSAParams(margin=safety.margin_m, k1=safety.k1, k2=safety.k2,
                                      eta=safety.eta, slack_weight=safety.slack_weight,
                                      max_pairs=safety.max_constraints,
                                      candidates=max(6, safety.max_constraints))
        self.dt = client.config.period_s
        self.outputs = TickOutputs(self.nq)
        self.separation = SeparationSpeed.from_safety(safety)
        self.human = HumanFeed(human_max_age_s, FanucTick.HUMAN_ESTIMATE,
                               noise_sigmas=safety.human_noise_sigmas,
                               noise_max_m=safety.human_noise_max_m)
        self.contact = ContactMonitor(model)
        self._data = model.make_data()
        self._names = tuple(f"human_{i}" for i in range(256))
        self._monitored: HumanCapsules | None = None
        self._tick: FanucTick | None = None
        self._tick_in: TickInput | None = None
        self._tick_out = TickOutput(self.nq)
        self.safety_result = SafetyResult.INACTIVE
        # commanded state (rad, URDF convention)
        self.q = np.zeros(self.nq)
        self.dq = np.zeros(self.nq)
        self.ddq = np.zeros(self.nq)
        self._jerk = np.zeros(self.nq)     # braking jerk and its viable box
        self._lo = np.zeros(self.nq)
        self._hi = np.zeros(self.nq)
        self._status = None
        # (q, dq, ddq) after each step of this tick (q is its command), and of the last
        # command the robot took
        self._states = np.zeros((_MAX_CATCH_UP, 3, self.nq))
        self._seqs = [0] * _MAX_CATCH_UP
        self._n_commands = 0
        self._sent = np.zeros((3, self.nq))
        # a whole catch-up tick and the steps before it
        self._trace = StepTrace(self.nq, depth=_MAX_CATCH_UP + 6)
        self._planners: dict[float, RuckigJPC | MinNormJPC] = {}
        self._jpc_in = JPCInput(self.nq)       # for settling at rest (see _brake_step)
        self._jpc_out = JPCOutput(self.nq)
        self.limits: JointLimits | None = None
        self._brake: BrakingProfile | None = None
        self._box: JerkBox | None = None
        self._settle_at: np.ndarray | None = None
        self._gripper_target: bool | None = None
        self._gripper_carried_by = 0       # seq of the first command carrying the target
        self._gripper_bit = _read_back_bit(client.config)

    @classmethod
    def from_profile(cls, profile, model) -> FanucPipeline:
        config: FanucConfig | None = profile.fanuc
        if config is None:
            raise ConfigError("the FANUC rt loop needs a [fanuc] section", field="fanuc")
        return cls(model, StreamMotionClient(config.validate()), tracking=profile.tracking,
                   safety=profile.safety, human_max_age_s=profile.rt.human_max_age_s)

    # -- lifecycle ---------------------------------------------------------------------
    def activate(self) -> None:
        client = self.client
        client.configure()
        self.limits = command_limits(client, self.model)
        self._brake = BrakingProfile(self.limits, self.dt)
        self._box = JerkBox(self.limits, self.dt)
        self._planned_v_max = self.limits.v_max * self.tracking.velocity_scale
        for level in self.separation.levels():     # no planner is built inside a tick
            self._planner(level)
        self._tick = FanucTick(self.model, jpc=self._planner(1.0), params=self.jssa_params,
                               dt=self.dt, limits=self.limits)
        self._tick_in = TickInput(self.nq, self.human.state)
        status = client.activate()
        self._count_packets()
        self.q[:] = status.q
        self.dq[:] = 0.0
        self.ddq[:] = 0.0
        self._sent[:] = (self.q, self.dq, self.ddq)
        self._publish_state()

    def finish(self) -> None:
        """last_data at the last commanded position, wait for rest, Stop, close."""
        self.client.cleanup()

    def reset(self) -> str | None:
        """Nothing latches on our side; an alarmed controller needs its own reset."""
        latest = self.client.latest
        if latest is None or latest.sysrdy:
            return None
        return ("the controller is not ready (SYSRDY off): clear its alarm on the teach "
                "pendant, then reset again")

    # -- the tick ----------------------------------------------------------------------
    def read(self, t: float, period: float) -> Result:
        self.outputs.replied = False
        status = self.client.poll()
        self._count_packets()
        self._status = status
        if status is None:
            return Result.OK
        if not status.sysrdy:
            # the controller has stopped the arm itself; rest is what it reports, and once
            # at rest the state is where it holds the arm, not the last command's rates
            # (which it no longer executes: the state said 0.8 rad/s for ever after a
            # buffer underflow)
            if not status.in_motion:
                self.q[:] = status.q
                self.dq[:] = 0.0
                self.ddq[:] = 0.0
                self._sent[:] = (self.q, self.dq, self.ddq)
                self._publish_state()
            self.outputs.at_rest = not status.in_motion
            self.outputs.fault_code = 1
            self.outputs.fault_text = (f"controller alarm: SYSRDY cleared in status "
                                       f"{status.seq} (bits 0x{status.bits:x})")
            return Result.ERROR
        if not status.ready:
            self.outputs.fault_text = f"robot program left IBGN (status {status.seq})"
            return Result.DEACTIVATE
        self._confirm_gripper(status)
        return Result.OK

    def update(self, t: float, period: float, inputs: TickInputs) -> Result:
        if inputs.human_new:
            self._take_human(inputs)
        if inputs.gripper_new:
            self.client.set_gripper(inputs.gripper_close)
            self._gripper_target = inputs.gripper_close
            self._gripper_carried_by = 0
        pending = self.client.pending if self._status is not None else range(0)
        n = len(pending)
        if n > _MAX_CATCH_UP:
            self.outputs.fault_code = 2
            self.outputs.fault_text = (f"{n} robot cycles unanswered: more than the "
                                       f"controller buffers ({_MAX_CATCH_UP})")
            return Result.ERROR
        # One control step per unanswered status: after a late tick every missed cycle
        # still gets its own jerk-bounded command (never an interpolated jump).
        tracked = (n > 0 and inputs.mode == Mode.TRACK and inputs.goal_active
                   and self.human.state_at(t))
        exempt = inputs.human_contact[:inputs.human_n] if inputs.contact else None
        for k in range(n):
            if tracked:
                self._track(inputs, exempt)
                kind = "track, planner sample refused" if self._tick.sample_refused else "track"
                self._trace.record(pending[k], kind, self.q, self.dq, self.ddq,
                                   self._tick_out.u)
            else:
                kind = self._brake_step()
                integrate_jerk(self.q, self.dq, self.ddq, self._jerk, self.dt, self.q,
                               self.dq, self.ddq)
                self._trace.record(pending[k], kind, self.q, self.dq, self.ddq, self._jerk)
            state = self._states[k]
            state[0], state[1], state[2] = self.q, self.dq, self.ddq
            self._seqs[k] = pending[k]
        self._n_commands = n
        if exempt is not None and self._monitored is not None:
            # the commanded state moves only on control steps and the person only with
            # new frames: between them the last verdict stands (a fifth of a ms saved)
            if n or inputs.human_new or not self.outputs.contact:
                self.contact.measure(self.q, self._monitored.segments,
                                     self._monitored.radii, exempt, self.outputs)
        else:
            if not tracked:           # FanucTick measured the distance when it ran
                self._monitor_distance(inputs)
            self.contact.outside(self.outputs)
        self._publish_state(inputs)
        return Result.OK

    def write(self, t: float, period: float) -> Result:
        out = self.outputs
        for k in range(self._n_commands):
            result = self.client.send_command(self._states[k, 0], seq=self._seqs[k])
            if not result:
                out.fault_code = int(result.outcome)
                out.fault_text = f"command for seq {self._seqs[k]} not sent: {result.reason}"
                self._explain_refusal(result, k)
                self._back_to_last_sent(k)
                self._n_commands = 0
                return Result.ERROR
        if self._n_commands:
            self._sent[:] = self._states[self._n_commands - 1]
            if self._gripper_target is not None and not self._gripper_carried_by:
                self._gripper_carried_by = self._seqs[0]
            out.replied = True
            out.status_to_command_s = self.client.last_reply_latency_s
            out.missed_replies += self._n_commands - 1
        self._n_commands = 0
        return Result.OK

    def _back_to_last_sent(self, k: int) -> None:
        """Command ``k`` of this tick was refused: the commanded state goes back to the last
        command the robot took (``k - 1``, or the previous tick's last). The FAULT's brake
        then starts where the robot is; from the refused state every braking command was
        refused again, the controller's buffer ran dry and it stopped the arm itself
        (MOTN-603)."""
        if k > 0:
            self._sent[:] = self._states[k - 1]
        self.q[:], self.dq[:], self.ddq[:] = self._sent
        self._trace.drop(self._n_commands - k)      # the steps never sent
        self._publish_state()

    def _explain_refusal(self, result, k: int) -> None:
        """The control steps up to a refused command, on stderr (the daemon's log): the
        refusal is a FAULT, and only these steps can show where the sequence jumped
        (``StepTrace``). FANUC axis n is URDF joint n - 1, except J3 = q3 - q2."""
        violation = result.violation
        axis = violation.axis if violation is not None else 0
        trace = self._trace.describe(joint=axis - 1 if axis not in (0, 3) else None,
                                     pair=(2, 1) if axis == 3 else None,
                                     until=self._seqs[k])
        print(f"handover rt: command {k + 1} of {self._n_commands} this tick refused "
              f"({result.reason}); the steps up to it: {trace}", file=sys.stderr, flush=True)

    # -- parts of the tick --------------------------------------------------------------
    def _count_packets(self) -> None:
        """The client's wire counters into the outputs: the published state then shows
        foreign, malformed, missed and stale robot packets (four stores a tick)."""
        counters, out = self.client.counters, self.outputs
        out.foreign_packets = counters.foreign_packets
        out.malformed_packets = counters.malformed_packets
        out.missed_statuses = counters.missed_statuses
        out.stale_statuses = counters.stale_statuses

    def _confirm_gripper(self, status) -> None:
        """The gripper state the robot confirms (see the module docstring)."""
        if self._gripper_bit is not None:
            closed = bool(status.digital_input & self._gripper_bit)
            self.outputs.gripper = int(GripperState.CLOSED if closed else GripperState.OPEN)
        elif self._gripper_carried_by and status.seq > self._gripper_carried_by:
            self.outputs.gripper = int(GripperState.CLOSED if self._gripper_target
                                       else GripperState.OPEN)

    def _take_human(self, inputs: TickInputs) -> None:
        """A new frame: into the motion estimate (for JSSA) and the distance monitor."""
        self.human.take(inputs, inputs.human_t_capture)
        n = inputs.human_n
        self._monitored = HumanCapsules(names=self._names[:n],
                                        segments=inputs.human_segments[:n],
                                        radii=inputs.human_radii[:n]) if n else None

    def _monitor_distance(self, inputs: TickInputs) -> None:
        """d(q, E) at the commanded state with the newest capsules (between control steps)."""
        out = self.outputs
        out.active_constraints = 0
        if self._monitored is None:
            out.min_distance = float("inf")
            return
        self._data.update(self.q, self.dq)
        out.min_distance = robot_human_distance(self._data, self._monitored).min_distance

    def _planner(self, speed_scale: float):
        key = round(speed_scale, 2)
        planner = self._planners.get(key)
        if planner is None:   # once per new speed scale: goals are rare, ticks are not
            tr, lim = self.tracking, self.limits
            scaled = JointLimits(q_lower=lim.q_lower, q_upper=lim.q_upper,
                                 v_max=lim.v_max * tr.velocity_scale * key,
                                 a_max=lim.a_max * tr.acceleration_scale,
                                 j_max=lim.j_max * tr.jerk_scale)
            if tr.planner == "min_norm":
                planner = MinNormJPC(scaled, self.dt, travel_time=tr.travel_time_s)
            else:
                # No minimum_duration: the state is written back every cycle, so ruckig
                # replans every cycle, and a minimum duration would then always lie a
                # full travel time ahead (the motion would creep and never finish).
                planner = RuckigJPC(scaled, self.dt)
            self._planners[key] = planner
        return planner

    def _track(self, inputs: TickInputs, exempt: np.ndarray | None) -> None:
        """One FanucTick: JPC toward the goal, d(q, E), JSSA, the next commanded state;
        the pairs with the capsules ``exempt`` marks (contact mode) are left out of d(q, E)."""
        tick, tin, tout = self._tick, self._tick_in, self._tick_out
        # speed and separation from the filter's pairs of the step before
        tick.jpc = self._planner(min(inputs.speed_scale, self.separation.scale(
            tick.pairs, self._planned_v_max, self.dq, self.ddq)))
        # in a delivery the filter may retreat at the goal's own cap, not the slower one
        # speed and separation gives the approach (see the module docstring)
        tick.filter_box = self._planner(inputs.speed_scale).box if exempt is not None else None
        tin.q[:] = self.q
        tin.dq[:] = self.dq
        tin.ddq[:] = self.ddq
        tin.goal[:] = inputs.goal_q
        tin.human = self.human.state
        tin.contact = exempt
        self.safety_result = tick.step(tin, tout)
        self.q[:] = tout.q
        self.dq[:] = tout.dq
        self.ddq[:] = tout.ddq
        self._settle_at = None
        out = self.outputs
        out.min_distance = float(tout.min_distance)
        out.active_constraints = int(tout.active)

    def _brake_step(self) -> str:
        """Maximum deceleration inside the bounds, then settle exactly at rest.

        The braking profile stops giving jerk once the remaining stop is shorter than one
        cycle, which leaves a residual velocity of up to j_max dt^2; the position planner
        then brings the arm to rest at the point where it was when that happened.
        Returns which of the two this step was ("brake" or "settle", for the trace).
        """
        self._brake.step(self.q, self.dq, self.ddq, self._jerk)
        if np.any(self._jerk) or self.outputs.at_rest:
            self._settle_at = None
            self._box.compute(self.q, self.dq, self.ddq, self._lo, self._hi)
            np.clip(self._jerk, self._lo, self._hi, out=self._jerk)
            return "brake"
        if self._settle_at is None:
            self._settle_at = self.q.copy()
        jin, jout = self._jpc_in, self._jpc_out
        jin.set_state(self.q, self.dq, self.ddq)
        jin.goal[:] = self._settle_at
        self._planner(1.0).step(jin, jout)
        self._jerk[:] = jout.jerk
        return "settle"

    def _publish_state(self, inputs: TickInputs | None = None) -> None:
        out = self.outputs
        out.q[:] = self.q
        out.dq[:] = self.dq
        out.ddq[:] = self.ddq
        out.at_rest = bool(np.max(np.abs(self.dq)) < _REST_VELOCITY
                           and np.max(np.abs(self.ddq)) < _REST_ACCELERATION)
        out.goal_reached = bool(
            inputs is not None and inputs.goal_active and out.at_rest
            and np.max(np.abs(self.q - inputs.goal_q)) <= self.tracking.goal_tolerance_rad)
