"""Scenario files: who stands where, in which light, doing what (TOML, docs/scenarios.md).

A scenario drives the simulated person (task/sim_human.py) and names the robot, the sensor
and the lighting whose noise the simulation applies (paper Table 1). The schema is a set
of msgspec Structs: msgspec does the typed decoding and range checks (``Meta``); this
module adds the cross-field checks. Every error is a ``ConfigError`` naming the file, the
line and the dotted field (``timeline[2].speed_mps``), a syntax error its line and column:
``handover.tomlfile`` parses, converts and finds the lines, as for robot profiles.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from handover.errors import ConfigError
from handover.tomlfile import convert, line_of, parse

__all__ = [
    "Scenario", "Camera", "Room", "Person", "Noise", "SceneObject", "Expect", "Action",
    "Stand", "Request", "Reach", "Take", "RestArm", "LeanIn", "Walk", "HandBack", "Leave",
    "load_scenario", "parse_scenario", "ROBOTS", "SENSORS", "LIGHTINGS",
]

ROBOTS = ("fanuc_lrmate200id7l", "kinova_gen3_7dof")
SENSORS = ("realsense_openpose", "kinect_v2")
LIGHTINGS = ("bright", "dark")

Vec3 = Annotated[tuple[float, float, float], msgspec.Meta(description="x, y, z in m, base frame")]
Vec2 = Annotated[tuple[float, float], msgspec.Meta(description="x, y in m, base frame")]
Duration = Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)]
Side = Literal["right", "left"]


class _Base(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class Camera(_Base, kw_only=True):
    """Where the sensor sits, in the robot base frame; its optical axis points at look_at."""
    position: Vec3 = (1.9, 0.0, 0.55)
    look_at: Vec3 = (0.9, 0.0, 0.1)


class Room(_Base, kw_only=True):
    """Heights in the base frame: the table top the objects (and a resting arm) lie on,
    and the floor the person stands on."""
    table_z: Annotated[float, msgspec.Meta(ge=-2.0, le=2.0)] = 0.0
    floor_z: Annotated[float, msgspec.Meta(ge=-3.0, le=0.5)] = -0.8


class Person(_Base, kw_only=True):
    """The person at the start: feet centre on the floor, facing a point, body height."""
    position: Vec2 = (0.9, 0.0)
    facing: Vec2 = (0.0, 0.0)
    height_m: Annotated[float, msgspec.Meta(ge=1.2, le=2.2)] = 1.75
    hand: Side = "right"


class Noise(_Base, kw_only=True):
    """Overrides of the sensor/lighting noise model (defaults: paper Table 1, docs)."""
    std_m: Vec3 | None = None
    dropout_rate: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None = None
    false_detection_rate: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] | None = None


class SceneObject(_Base, kw_only=True):
    """An object the robot can hand over: where it lies and where it goes back."""
    name: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    position: Vec3
    place: Vec3 | None = None


class _Action(_Base, tag_field="action", kw_only=True):
    duration_s: Duration = 1.0


class Stand(_Action, tag="stand", kw_only=True):
    """Upright, both arms hanging."""


class Request(_Action, tag="request", kw_only=True):
    """Palm raised in front of the shoulder and held: the handover intention."""
    hand: Side | None = None


class Reach(_Action, tag="reach", kw_only=True):
    """Offer the hand at ``target`` (clamped to the arm's reach)."""
    target: Vec3
    hand: Side | None = None


class Take(_Action, tag="take", kw_only=True):
    """Close the hand on ``object`` and hold it there for ``duration_s``; it is now held.

    With a robot to watch (``wait_for_tool``, the default), the person first waits, up to
    ``timeout_s``, until the robot's tool has rested (0.8 s) within ``reach_m`` of the
    hand, then moves the hand onto it at a human hand speed. Without one: where the hand
    is."""
    object: str
    wait_for_tool: bool = True
    timeout_s: Duration = 20.0
    reach_m: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.25


class RestArm(_Action, tag="rest_arm", kw_only=True):
    """Lay the forearm on the table with the wrist at ``point`` (its z is the table's)."""
    point: Vec2
    arm: Side = "left"


class LeanIn(_Action, tag="lean_in", kw_only=True):
    """Lean the upper body toward the facing point; ``distance_m`` moves the neck, 0 = upright."""
    distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)]


class Walk(_Action, tag="walk", kw_only=True):
    """Walk to ``to`` at ``speed_mps``; the duration is distance / speed when not given.
    ``arms = "keep"`` carries the arms' pose along (a hand held out stays out), "down"
    lowers them."""
    to: Vec2
    speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 1.0
    duration_s: Duration | None = None  # type: ignore[assignment]
    arms: Literal["down", "keep"] = "down"


class HandBack(_Action, tag="hand_back", kw_only=True):
    """Offer the held ``object`` back at ``target`` (default: 0.4 m in front, below the
    shoulder), then lower the empty hand.

    With a robot to watch (``wait_for_robot``, the default), the hand stays out until the
    robot's gripper, open before, has been closing on the object for ``release_hold_s``
    with the tool within ``release_radius_m`` of the hand, at most ``timeout_s`` (with no
    gripper state to watch: the tool slower than 5 cm/s there instead). Without a robot:
    ``duration_s``."""
    object: str
    target: Vec3 | None = None
    wait_for_robot: bool = True
    timeout_s: Duration = 30.0
    release_radius_m: Annotated[float, msgspec.Meta(gt=0.0, le=0.5)] = 0.15
    release_hold_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.4


class Leave(_Action, tag="leave", kw_only=True):
    """Walk to ``to`` and leave the sensor's view: no detections until a later ``walk``
    brings the person back (actions in between happen out of view)."""
    to: Vec2
    speed_mps: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 1.0
    duration_s: Duration | None = None  # type: ignore[assignment]


Action = Stand | Request | Reach | Take | RestArm | LeanIn | Walk | HandBack | Leave


class Expect(_Base, kw_only=True):
    """What a run of the scenario against the whole system must show (the reliability
    suite checks it): whether the handover completes (None: either way, as long as the
    robot stays safe) and whether the distance may dip below the safety margin (a person
    walking into a robot at rest can close the gap however the robot behaves)."""
    completed: bool | None = None
    margin_may_be_breached: bool = False


class Scenario(_Base, kw_only=True):
    """A whole scenario file (docs/scenarios.md)."""
    robot: Literal["fanuc_lrmate200id7l", "kinova_gen3_7dof"]
    sensor: Literal["realsense_openpose", "kinect_v2"] = "realsense_openpose"
    lighting: Literal["bright", "dark"] = "bright"
    name: str = ""
    rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=120.0)] = 30.0
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0
    camera: Camera = Camera()
    room: Room = Room()
    person: Person = Person()
    noise: Noise = Noise()
    objects: tuple[SceneObject, ...] = ()
    expect: Expect = Expect()
    timeline: Annotated[tuple[Action, ...], msgspec.Meta(min_length=1)]

    @property
    def layout(self) -> str:
        """The keypoint layout the chosen sensor reports."""
        return "kinect_v2" if self.sensor == "kinect_v2" else "body_25"

    def object(self, name: str) -> SceneObject:
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(name)


def action_duration(action: Action, start_xy: tuple[float, float]) -> float:
    """Seconds the action lasts; walks without a duration take distance / speed."""
    if isinstance(action, (Walk, Leave)) and action.duration_s is None:
        dist = math.dist(start_xy, action.to)
        return max(dist / action.speed_mps, 1e-3)
    return float(action.duration_s)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; errors name the file, line and field."""
    path = Path(path)
    return parse_scenario(path.read_text(encoding="utf-8"), path=str(path))


def parse_scenario(text: str, *, path: str | None = None) -> Scenario:
    """Validate a scenario's text; ``path`` is the file its errors name."""
    scenario = convert(parse(text, path=path), Scenario, text, path=path)
    _check_references(scenario, text, path)
    return scenario


def _check_references(sc: Scenario, text: str, path: str | None) -> None:
    names = [o.name for o in sc.objects]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise ConfigError(f"object name '{name}' is used twice", path=path,
                              field=f"objects[{i}].name",
                              line=line_of(text, ["objects", i, "name"]))
    for i, action in enumerate(sc.timeline):
        obj = getattr(action, "object", None)
        if isinstance(action, (Take, HandBack)) and obj not in names:
            allowed = ", ".join(names) if names else "none defined"
            raise ConfigError(f"unknown object '{obj}' (objects: {allowed})", path=path,
                              field=f"timeline[{i}].object",
                              line=line_of(text, ["timeline", i, "object"]))
    if math.dist(sc.camera.position, sc.camera.look_at) < 0.1:
        raise ConfigError("camera look_at must be at least 0.1 m from its position",
                          path=path, field="camera.look_at",
                          line=line_of(text, ["camera", "look_at"]))
    if math.dist(sc.person.position, sc.person.facing) < 0.05:
        raise ConfigError("person.facing must differ from person.position", path=path,
                          field="person.facing", line=line_of(text, ["person", "facing"]))
