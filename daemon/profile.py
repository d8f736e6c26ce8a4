"""The robot profile: one TOML file (deploy/config/<robot_id>.toml) configures one robot.

Sections: ``[robot]`` (which arm, its name on Zenoh, capsule set, tool), ``[rt]`` (the rt
loop's scheduling, ``handover.rt_loop.config.RtConfig``), ``[safety]`` (SSA / JSSA),
``[tracking]`` (JPC / PD), ``[zenoh]`` (session and publication), ``[task]`` (the planner:
home, objects, g() and f(); ``handover.task.planner_config.TaskConfig``), and exactly one adapter
section: ``[fanuc]`` (``handover.adapters.fanuc.config.FanucConfig``) or ``[kortex]``
(``handover.adapters.kortex.config.KortexConfig``), each decoded by the adapter's own type.

Decoding is msgspec's typed ``convert`` of the parsed TOML, so a wrong type, an unknown
key or a value outside a ``Meta`` bound is reported with its dotted field; ``load_profile``
turns that into a ``ConfigError`` naming the file, the line and the field, and a TOML
syntax error into one starting ``file:line:column:`` (``handover.tomlfile``). Everything is
frozen: a running daemon never changes its profile. The rt loop imports this module, so
it must never import zenoh.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import msgspec

import handover.deploy
from handover.adapters.fanuc.config import FanucConfig
from handover.adapters.kortex.config import KortexConfig
from handover.errors import ConfigError
from handover.proto.keys import check_segment
from handover.rt_loop.config import RtConfig
from handover.task.planner_config import TaskConfig
from handover.tomlfile import convert, line_of, located, parse

__all__ = ["RobotSection", "SafetyConfig", "TrackingConfig", "ZenohConfig", "RobotProfile",
           "load_profile", "profile_path", "CONFIG_DIR", "DEFAULT_STATE_RATE_HZ"]

CONFIG_DIR = Path(handover.deploy.__file__).resolve().parent / "config"

RobotId = Literal["fanuc_lrmate200id7l", "kinova_gen3_7dof"]
Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Fraction = Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]

# State publication rate by robot when [zenoh] state_rate_hz is absent: the FANUC's
# Stream Motion cycle (8 ms) and the Gen3 loop rate.
DEFAULT_STATE_RATE_HZ = {"fanuc_lrmate200id7l": 125.0, "kinova_gen3_7dof": 30.0}
_ADAPTER_SECTION = {"fanuc_lrmate200id7l": "fanuc", "kinova_gen3_7dof": "kortex"}


class _Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class RobotSection(_Section):
    """Which arm this is. ``name`` is its key segment on Zenoh (``handover/<name>/...``),
    defaulting to ``id``; ``capsule_set`` and ``tool`` select the model's capsules and
    tool (``handover.models.robot.load_robot``); ``home`` is a rest pose (rad) if given."""

    id: RobotId
    name: str = ""
    capsule_set: str = "full"
    tool: str = "default"
    home: tuple[float, ...] | None = None

    @property
    def key_name(self) -> str:
        return self.name or self.id


class SafetyConfig(_Section):
    """The safety controller (JSSA on the FANUC's jerk, SSA on the Gen3's acceleration).

    ``margin_m``: required surface distance d_min. JSSA index
    phi = d_min^2 - d|d| - k1 d' - k2 d''; SSA uses phi = d_min^2 - d|d| - k1 d' (k2 unused).
    ``eta``: required decrease rate of phi while phi >= 0. ``max_constraints``: how many
    nearest robot/human capsule pairs get a constraint. ``slack_weight``: cost of the
    slack that keeps the QP feasible under the jerk/acceleration bounds.
    ``human_min_confidence``: keypoints at or below this confidence count as not detected
    (their limb is covered by an inflated sphere; a frame missing head or torso is refused).
    ``keypoint_hold_s``: a keypoint not detected in a frame but detected at most this long
    before is held at its last position instead (0 turns the hold off), and
    ``human_speed_mps`` grows every part built from a held keypoint by that speed times
    its age; 2.0 m/s is ISO 13855's hand/arm approach speed, and the floor is its 1.6 m/s
    walking speed (daemon/human_hold.py).
    ``contact_speed_scale``: the speed scale a contact goal (one with ``contact_parts``,
    a delivery to the hand) is capped at.
    ``separation_slow_m``, ``separation_min_scale``, ``separation_reaction_s``,
    ``separation_decel_mps2``: speed and separation (``rt_loop/separation.py``): every
    robot/human pair nearer than ``separation_slow_m`` bounds the goal's speed scale so
    that the fastest the arm could close it is a speed from which it stops before the
    margin (that reaction time, then that deceleration) while the person keeps coming at
    the speed measured on that pair, down to
    ``separation_min_scale``; 0 turns it off, otherwise it must exceed ``margin_m``.
    ``human_noise_sigmas``: the safety filter sees every human capsule grown by this many
    standard deviations of its measured jitter, up to ``human_noise_max_m``
    (rt_loop/human_feed.py; 0 turns it off).
    ``track_max_speed_mps``, ``track_jump_tolerance_m``, ``track_settle_s``: a frame in
    which the skeleton as a whole (the median keypoint displacement) moved further than
    that speed times the capture interval plus the tolerance is a jumped track, refused
    together with the frames of the following ``track_settle_s`` (daemon/track_gate.py;
    0 turns the gate off).
    Defaults are the closed-loop suite's (docs/control.md): k1 2.0 s, k2 0.6 s^2, eta
    0.5 m^2/s, 3 constraints (at most 8: each adds a QP row every 8 ms tick). The lab's
    (Stream_Motion_Controller: k1 0.1, k2 0.001) give the jerk almost no gain in phi', so
    the constraint is infeasible exactly when the arm must brake (control/jssa.py).
    """

    margin_m: NonNegative = 0.05
    k1: NonNegative = 2.0
    k2: NonNegative = 0.6
    eta: NonNegative = 0.5
    max_constraints: Annotated[int, msgspec.Meta(ge=1, le=8)] = 3
    slack_weight: Positive = 1e4
    human_min_confidence: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.3
    keypoint_hold_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.3
    human_speed_mps: Annotated[float, msgspec.Meta(ge=1.6, le=10.0)] = 2.0
    contact_speed_scale: Fraction = 0.3
    separation_slow_m: Annotated[float, msgspec.Meta(ge=0.0, le=3.0)] = 0.0
    separation_min_scale: Fraction = 0.1
    separation_reaction_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.1
    separation_decel_mps2: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 2.0
    human_noise_sigmas: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 2.0
    human_noise_max_m: Annotated[float, msgspec.Meta(ge=0.0, le=0.2)] = 0.03
    track_max_speed_mps: Annotated[float, msgspec.Meta(ge=1.6, le=10.0)] = 3.0
    track_jump_tolerance_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.15
    track_settle_s: Annotated[float, msgspec.Meta(ge=0.0, le=2.0)] = 0.3


class TrackingConfig(_Section):
    """The tracking controller: JPC (FANUC) or PD (Gen3).

    ``planner``: "ruckig" (time-optimal, jerk-limited), "min_norm" (the lab's minimum-norm
    jerk sequence) or "pd" (Gen3). ``travel_time_s``: the JPC's nominal travel time (a
    minimum duration for ruckig). ``velocity_scale``/``acceleration_scale``/``jerk_scale``:
    fractions of the model's limits the tracker may use. ``goal_tolerance_rad``: a goal is
    reached when every joint is this close and the robot is at rest. ``kp``/``kd``: PD
    gains (1/s^2, 1/s), Gen3 only. ``goal_max_age_s``: a goal published on the ``goal``
    topic that waited longer than this in the daemon since its receipt is refused (its
    ``t_sent`` is on the sender's clock, never compared with ours).
    """

    planner: Literal["ruckig", "min_norm", "pd"] = "ruckig"
    travel_time_s: Positive = 1.0
    velocity_scale: Fraction = 1.0
    acceleration_scale: Fraction = 1.0
    jerk_scale: Fraction = 1.0
    goal_tolerance_rad: Positive = 0.0175
    kp: NonNegative = 4.0
    kd: NonNegative = 4.0
    goal_max_age_s: Positive = 1.0


class ZenohConfig(_Section):
    """The daemon's Zenoh session and publication.

    ``config_file``: a Zenoh JSON5 config (relative paths are relative to the profile
    file); ``mode``, ``listen``, ``connect`` and ``multicast_scouting`` are applied on top
    of it. Multicast scouting is off and endpoints explicit by default, so sessions link
    in well under a second on any network and never discover strangers.
    ``state_rate_hz``: state publication rate (default: 125 Hz FANUC, 30 Hz Gen3).
    """

    config_file: str = ""
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    state_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] | None = None


class RobotProfile(_Section):
    """One robot's complete configuration, as decoded from its TOML file."""

    robot: RobotSection
    rt: RtConfig = RtConfig()
    safety: SafetyConfig = SafetyConfig()
    tracking: TrackingConfig = TrackingConfig()
    zenoh: ZenohConfig = ZenohConfig()
    fanuc: FanucConfig | None = None
    kortex: KortexConfig | None = None
    task: TaskConfig = TaskConfig()

    @property
    def name(self) -> str:
        """The robot's key segment on Zenoh."""
        return self.robot.key_name

    @property
    def adapter_section(self) -> str:
        """"fanuc" or "kortex": which adapter drives this robot."""
        return _ADAPTER_SECTION[self.robot.id]

    @property
    def adapter(self) -> Any:
        """The adapter's own config (FanucConfig or KortexConfig)."""
        return getattr(self, self.adapter_section)

    @property
    def state_rate_hz(self) -> float:
        return self.zenoh.state_rate_hz or DEFAULT_STATE_RATE_HZ[self.robot.id]

    def with_robot_address(self, address: str) -> RobotProfile:
        """The same profile with the adapter talking to ``address`` (``--robot-address``)."""
        adapter = msgspec.structs.replace(self.adapter, address=address)
        return msgspec.structs.replace(self, **{self.adapter_section: adapter})

    def to_builtins(self) -> dict[str, Any]:
        """Plain data (for the ``config`` RPC and logs)."""
        return msgspec.to_builtins(self)


def profile_path(profile: str | Path) -> Path:
    """A profile argument is a file path or a shipped robot id (deploy/config/<id>.toml)."""
    path = Path(profile)
    if path.exists():
        return path
    if path.suffix == ".toml":
        raise ConfigError("profile file does not exist", path=str(path))
    shipped = CONFIG_DIR / f"{profile}.toml"
    if shipped.exists():
        return shipped
    known = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
    raise ConfigError(f"no profile file '{profile}' and no shipped profile of that name "
                      f"(shipped: {', '.join(known) or 'none'})", field="profile")


def load_profile(profile: str | Path) -> RobotProfile:
    """Read, decode and check a profile; ``ConfigError`` names file, line and field."""
    path = profile_path(profile)
    text = path.read_text(encoding="utf-8")
    try:
        decoded = convert(parse(text, path=str(path)), RobotProfile, text, path=str(path))
    except ConfigError as exc:
        if exc.field == "robot.id":
            raise ConfigError(f"{exc.reason}; known robots: {', '.join(get_args(RobotId))}",
                              path=exc.path, field=exc.field, line=exc.line) from None
        raise
    return _checked(decoded, path, text)


def _checked(profile: RobotProfile, path: Path, text: str) -> RobotProfile:
    """Cross-field checks msgspec cannot express, and path resolution."""
    def fail(field: str, message: str) -> ConfigError:
        return ConfigError(message, path=str(path), field=field, line=line_of(text, field))

    try:
        check_segment(profile.robot.key_name, "robot.name")
    except Exception as exc:
        raise fail("robot.name", str(exc)) from None
    wanted = profile.adapter_section
    if profile.adapter is None:
        raise fail(wanted, f"robot {profile.robot.id} needs a [{wanted}] section")
    other = "kortex" if wanted == "fanuc" else "fanuc"
    if getattr(profile, other) is not None:
        raise fail(other, f"robot {profile.robot.id} is driven by [{wanted}]; "
                          f"remove the [{other}] section")
    if profile.robot.home is not None and not all(math.isfinite(x) for x in profile.robot.home):
        raise fail("robot.home", f"home {profile.robot.home} must be finite angles (rad)")
    safety = profile.safety
    if 0.0 < safety.separation_slow_m <= safety.margin_m:
        raise fail("safety.separation_slow_m",
                   f"separation_slow_m = {safety.separation_slow_m} must exceed "
                   f"margin_m = {safety.margin_m} (or be 0: off)")
    if profile.robot.id.startswith("kinova") and profile.tracking.planner != "pd":
        raise fail("tracking.planner", f"the Gen3 is tracked by 'pd', not "
                                       f"'{profile.tracking.planner}'")
    if profile.robot.id.startswith("fanuc") and profile.tracking.planner == "pd":
        raise fail("tracking.planner", "the FANUC is tracked by 'ruckig' or 'min_norm', not 'pd'")
    try:
        profile.rt.validate(str(path))
        if profile.fanuc is not None:
            profile.fanuc.validate(str(path))
    except ConfigError as exc:
        raise located(exc, text, str(path)) from None
    if profile.zenoh.config_file:
        resolved = (path.parent / profile.zenoh.config_file).resolve()
        if not resolved.is_file():
            raise fail("zenoh.config_file", f"Zenoh config file {resolved} does not exist")
        profile = msgspec.structs.replace(
            profile, zenoh=msgspec.structs.replace(profile.zenoh, config_file=str(resolved)))
    return profile
