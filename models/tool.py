"""Capsules and tools: the geometry a robot model carries besides its kinematics.

A capsule is a segment p0-p1 fixed in a link (or any frame) plus a radius: the set of
points within ``radius`` of the segment. A tool is a fixed tool-centre-point frame on the
flange plus the capsule that covers the tool's body. Both are small frozen values so that
a ``RobotModel`` built from them is immutable and hashable (``load_robot`` caches on them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from handover.errors import ModelError

__all__ = ["CapsuleSpec", "ToolSpec"]


def _vec3(value, what: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ModelError(f"{what} must be 3 finite numbers (metres), got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class CapsuleSpec:
    """Segment ``p0``-``p1`` in the frame ``link`` (metres) swept by a sphere of ``radius``.

    ``p0 == p1`` is a sphere (a "point capsule"), which the distance code handles.
    """

    name: str
    link: str
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "p0", _vec3(self.p0, f"capsule '{self.name}' p0"))
        object.__setattr__(self, "p1", _vec3(self.p1, f"capsule '{self.name}' p1"))
        r = float(self.radius)
        if not (math.isfinite(r) and r >= 0.0):
            raise ModelError(f"capsule '{self.name}' radius must be finite and >= 0, got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.p1, self.p0)))

    @classmethod
    def from_json(cls, obj: dict) -> CapsuleSpec:
        return cls(name=obj["name"], link=obj["link"], p0=obj["p0"], p1=obj["p1"],
                   radius=obj["radius"])

    def to_json(self) -> dict:
        return {"name": self.name, "link": self.link, "p0": list(self.p0), "p1": list(self.p1),
                "radius": self.radius}


@dataclass(frozen=True)
class ToolSpec:
    """A tool on the flange: TCP frame ``tcp_xyz``/``tcp_rpy`` relative to ``parent_frame``.

    The TCP becomes the robot's ``ee_frame`` ("tcp"). ``capsule`` (in any frame of the
    model, usually ``parent_frame``) joins the robot's capsule list last, so its index is
    ``len(robot.capsules) - 1``. A tool without capsule (``capsule=None``) only moves the TCP.
    """

    name: str
    parent_frame: str
    tcp_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    capsule: CapsuleSpec | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tcp_xyz", _vec3(self.tcp_xyz, f"tool '{self.name}' tcp_xyz"))
        object.__setattr__(self, "tcp_rpy", _vec3(self.tcp_rpy, f"tool '{self.name}' tcp_rpy"))

    @classmethod
    def from_json(cls, obj: dict) -> ToolSpec:
        capsule = obj.get("capsule")
        return cls(name=obj["name"], parent_frame=obj["parent_frame"], tcp_xyz=obj["tcp_xyz"],
                   tcp_rpy=obj["tcp_rpy"],
                   capsule=CapsuleSpec.from_json(capsule) if capsule else None,
                   source=obj.get("source", ""))

    def to_json(self) -> dict:
        return {"name": self.name, "parent_frame": self.parent_frame,
                "tcp_xyz": list(self.tcp_xyz), "tcp_rpy": list(self.tcp_rpy),
                "capsule": self.capsule.to_json() if self.capsule else None,
                "source": self.source}
