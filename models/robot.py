"""The robot model: kinematics (a Pinocchio model of our URDF), limits, capsules and tool.

A ``RobotModel`` is built once per process and never changes; threads share it. Each
thread makes its own ``RobotData`` (``robot.make_data()``) for the per-tick scratch, as
Pinocchio separates Model and Data.

Joint vectors are one angle per joint in URDF order (``robot.nq`` = 6 for the FANUC, 7
for the Gen3). Pinocchio represents a URDF *continuous* joint by (cos, sin), so its own
configuration is longer (11 for the Gen3); ``RobotData`` converts, and nothing outside
this package sees Pinocchio's layout. Velocities have the same layout in both.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from handover.errors import KinematicsError, ModelError, UnknownRobotError, ValidationError
from handover.models.tool import CapsuleSpec, ToolSpec

if TYPE_CHECKING:
    from handover.models.kinematics import RobotData

__all__ = ["ROBOT_IDS", "RobotModel", "load_robot", "robot_data_file", "TCP_FRAME"]

ROBOT_IDS = ("fanuc_lrmate200id7l", "kinova_gen3_7dof")
DATA_DIR = Path(__file__).with_name("data")
TCP_FRAME = "tcp"


def _readonly(values, dtype=float) -> np.ndarray:
    arr = np.array(values, dtype=dtype)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class RobotModel:
    """An arm: joint limits, dynamic limits, capsules, tool and the Pinocchio model.

    Read-only. ``q_lower``/``q_upper`` are -inf/+inf for continuous joints.
    ``capsules`` lists the link capsules of the selected set, then the tool capsule.
    """

    id: str
    title: str
    joint_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    continuous: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    limit_sources: MappingProxyType
    capsules: tuple[CapsuleSpec, ...]
    capsule_set: str
    capsule_source: str
    tool: ToolSpec | None
    ee_frame: str
    frames: tuple[str, ...]
    pin_model: pin.Model = field(repr=False)
    # Internals used by RobotData, fixed at load time.
    _pin_idx_q: np.ndarray = field(repr=False)        # per joint: index into Pinocchio's q
    _capsule_joint: np.ndarray = field(repr=False)    # per capsule: Pinocchio joint id
    _capsule_local: np.ndarray = field(repr=False)    # (K, 2, 3) endpoints in that joint's frame
    _capsule_radii: np.ndarray = field(repr=False)    # (K,)

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    @property
    def tool_capsule_index(self) -> int | None:
        """Index of the tool's capsule in ``capsules`` (None without a tool capsule)."""
        return len(self.capsules) - 1 if self.tool is not None and self.tool.capsule else None

    def make_data(self) -> RobotData:
        """Per-thread scratch for kinematics and capsule placement."""
        from handover.models.kinematics import RobotData
        return RobotData(self)

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of ``frame``; ``KinematicsError`` lists the frames that exist."""
        if frame not in self.frames:
            raise KinematicsError(f"{self.id} has no frame '{frame}'; frames: {', '.join(self.frames)}")
        return self.pin_model.getFrameId(frame)

    def check_q(self, q, what: str = "q", tolerance: float = 0.0) -> np.ndarray:
        """Validate a joint vector from outside; return it as a new float array.

        Raises ``ValidationError`` naming the joint, the value and the limit for a wrong
        length, a non-finite entry or a value outside the joint limits (+ ``tolerance``).
        """
        try:
            arr = np.array(q, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"{what} must be {self.nq} numbers (rad), got {q!r}",
                                  field=what, value=q, allowed=f"{self.nq} finite numbers") from exc
        if arr.shape != (self.nq,):
            raise ValidationError(
                f"{what} has {arr.size} joint values, {self.id} has {self.nq} joints "
                f"({', '.join(self.joint_names)})",
                field=what, value=arr.size, allowed=str(self.nq))
        for i, (name, v, lo, hi) in enumerate(zip(self.joint_names, arr, self.q_lower,
                                                   self.q_upper, strict=True)):
            if not np.isfinite(v):
                raise ValidationError(f"{what}[{i}] ({name}) is {v}, not a finite angle",
                                      field=f"{what}[{i}]", value=float(v), allowed="finite")
            if not (lo - tolerance <= v <= hi + tolerance):
                raise ValidationError(
                    f"{what}[{i}] ({name}) = {v:.6g} rad is outside {lo:.6g} <= {name} <= {hi:.6g} rad",
                    field=f"{what}[{i}]", value=float(v), allowed=f"[{lo:.6g}, {hi:.6g}]")
        return arr

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random configuration inside the limits (continuous joints in [-pi, pi))."""
        lo = np.where(self.continuous, -np.pi, self.q_lower)
        hi = np.where(self.continuous, np.pi, self.q_upper)
        return rng.uniform(lo, hi)

    def info(self) -> dict:
        """A JSON-ready description: joints, limits, frames, capsules, tool, sources."""
        def lim(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)
        return {
            "id": self.id,
            "title": self.title,
            "nq": self.nq,
            "joints": [
                {"name": n, "type": "continuous" if c else "revolute", "lower": lim(lo),
                 "upper": lim(hi), "v_max": float(v), "a_max": float(a), "j_max": float(j)}
                for n, c, lo, hi, v, a, j in zip(self.joint_names, self.continuous, self.q_lower,
                                                 self.q_upper, self.v_max, self.a_max, self.j_max,
                                                 strict=True)],
            "limit_sources": dict(self.limit_sources),
            "ee_frame": self.ee_frame,
            "frames": list(self.frames),
            "capsule_set": self.capsule_set,
            "capsule_source": self.capsule_source,
            "capsules": [c.to_json() for c in self.capsules],
            "tool": self.tool.to_json() if self.tool else None,
        }


def robot_data_file(robot_id: str) -> dict:
    """The parsed ``models/data/<robot_id>.json`` (limits, capsule sets, tools, sources)."""
    if robot_id not in ROBOT_IDS:
        raise UnknownRobotError(f"unknown robot id '{robot_id}'; known: {', '.join(ROBOT_IDS)}",
                                field="robot", value=robot_id, allowed=", ".join(ROBOT_IDS))
    with open(DATA_DIR / f"{robot_id}.json", encoding="utf-8") as f:
        return json.load(f)


def _resolve_tool(robot_id: str, spec: dict, tool: str | ToolSpec | None) -> ToolSpec | None:
    if tool is None or tool == "none":
        return None
    if isinstance(tool, ToolSpec):
        return tool
    if isinstance(tool, str) and tool in spec["tools"]:
        return ToolSpec.from_json(spec["tools"][tool])
    raise ModelError(f"{robot_id}: unknown tool '{tool}'; known: none, {', '.join(spec['tools'])}"
                     " or a ToolSpec")


def _add_tcp_frame(model: pin.Model, tool: ToolSpec | None, default_parent: str) -> None:
    parent_name = tool.parent_frame if tool else default_parent
    if not model.existFrame(parent_name):
        raise ModelError(f"tool parent frame '{parent_name}' does not exist")
    parent = model.frames[model.getFrameId(parent_name)]
    offset = pin.SE3(pin.rpy.rpyToMatrix(*tool.tcp_rpy), np.array(tool.tcp_xyz)) if tool \
        else pin.SE3.Identity()
    model.addFrame(pin.Frame(TCP_FRAME, parent.parentJoint, model.getFrameId(parent_name),
                             parent.placement * offset, pin.FrameType.OP_FRAME))


# Frame the TCP hangs on when the robot has no tool: the bare flange's approach frame.
_BARE_TCP_PARENT = {"fanuc_lrmate200id7l": "tool0", "kinova_gen3_7dof": "end_effector_link"}


@functools.lru_cache(maxsize=16)
def _load(robot_id: str, capsule_set: str, tool: str | ToolSpec | None) -> RobotModel:
    spec = robot_data_file(robot_id)
    if capsule_set not in spec["capsule_sets"]:
        raise ModelError(f"{robot_id}: unknown capsule set '{capsule_set}'; known: "
                         f"{', '.join(spec['capsule_sets'])}")
    model = pin.buildModelFromUrdf(str(DATA_DIR / spec["urdf"]))
    tool_spec = _resolve_tool(robot_id, spec, tool)
    _add_tcp_frame(model, tool_spec, _BARE_TCP_PARENT[robot_id])

    names, lower, upper, continuous, idx_q = [], [], [], [], []
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        names.append(model.names[jid])
        is_cont = joint.nq == 2           # Pinocchio's RUBZ etc.: unbounded revolute (cos, sin)
        continuous.append(is_cont)
        idx_q.append(joint.idx_q)
        lower.append(-np.inf if is_cont else model.lowerPositionLimit[joint.idx_q])
        upper.append(np.inf if is_cont else model.upperPositionLimit[joint.idx_q])

    set_spec = spec["capsule_sets"][capsule_set]
    capsules = [CapsuleSpec.from_json(c) for c in set_spec["capsules"]]
    if tool_spec is not None and tool_spec.capsule is not None:
        capsules.append(tool_spec.capsule)
    cap_joint, cap_local = [], []
    for cap in capsules:
        if not model.existFrame(cap.link):
            raise ModelError(f"capsule '{cap.name}' is on '{cap.link}', which {robot_id} lacks")
        frame = model.frames[model.getFrameId(cap.link)]
        cap_joint.append(frame.parentJoint)
        cap_local.append([frame.placement.act(np.array(cap.p0)), frame.placement.act(np.array(cap.p1))])

    limits = spec["limits"]
    return RobotModel(
        id=robot_id, title=spec["title"], joint_names=tuple(names),
        q_lower=_readonly(lower), q_upper=_readonly(upper), continuous=_readonly(continuous, bool),
        v_max=_readonly(limits["v_max"]), a_max=_readonly(limits["a_max"]),
        j_max=_readonly(limits["j_max"]),
        limit_sources=MappingProxyType({k: v for k, v in limits.items() if k.endswith("_source")}),
        capsules=tuple(capsules), capsule_set=capsule_set, capsule_source=set_spec["source"],
        tool=tool_spec, ee_frame=TCP_FRAME, frames=tuple(f.name for f in model.frames),
        pin_model=model, _pin_idx_q=_readonly(idx_q, int), _capsule_joint=_readonly(cap_joint, int),
        _capsule_local=_readonly(cap_local), _capsule_radii=_readonly([c.radius for c in capsules]))


def load_robot(robot_id: str, capsule_set: str = "full",
               tool: str | ToolSpec | None = "default") -> RobotModel:
    """Build (or return the cached) model of ``robot_id`` (one of ``ROBOT_IDS``).

    ``capsule_set``: FANUC "full" (mesh-derived, every link) or "cmu" (published);
    Gen3 "full", "full_vision", "sara" (published links 1-6) or "mesh". ``tool``:
    "default" (FANUC 0.23 m gripper, Gen3 Robotiq 2F-85), "none" / None, or a ``ToolSpec``.
    """
    if not isinstance(robot_id, str) or robot_id not in ROBOT_IDS:
        raise UnknownRobotError(f"unknown robot id '{robot_id}'; known: {', '.join(ROBOT_IDS)}",
                                field="robot", value=robot_id, allowed=", ".join(ROBOT_IDS))
    return _load(robot_id, capsule_set, tool)
