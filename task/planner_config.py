"""The planner's configuration: the ``[task]`` section of a robot profile.

    [task]
    home = [0.0, 0.0, 0.0, 0.0, -1.2, 0.0]       # rest pose (rad); default: [robot] home
    default_object = "drill"
    rate_hz = 30.0
    [task.objects.drill]
    position = [0.45, -0.35, 0.12]              # where the gripper picks it (base frame, m)
    [task.objects.pen]
    q = [0.9, 0.4, -0.2, 0.0, -1.1, 0.0]        # or a taught joint configuration (rad)
    [task.lighting]                             # g(): eq. 3
    lam = [1.0, 1.0, 1.0]
    [task.adaptation]                           # f(): Algorithm 1
    method = "fast"

Every field has a default that suits the paper's rigs, so a profile without ``[task]``
still runs a handover of a default object; a present field is checked by its type.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from handover.errors import ConfigError
from handover.tomlfile import convert, parse

__all__ = ["ObjectPlace", "LightingSection", "AdaptationSection", "TaskConfig",
           "load_task_config", "DEFAULT_OBJECTS"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


class _Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class ObjectPlace(_Section):
    """Where an object lives on the table: a gripper position (solved with IK from home)
    or a taught joint configuration ``q``; exactly one of the two."""

    position: tuple[float, float, float] | None = None
    q: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if (self.position is None) == (self.q is None):
            raise ValueError("give exactly one of 'position' (m) or 'q' (rad)")


class LightingSection(_Section):
    """g() tuning (``handover.task.lighting.LightingParams``)."""

    lam: tuple[NonNegative, NonNegative, NonNegative] = (1.0, 1.0, 1.0)
    u_safe: tuple[float, float, float] | None = None
    nominal_offset: tuple[float, float, float] | None = None
    nominal_distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=0.5)] = 0.10
    max_offset_m: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.25
    hand: Literal["right", "left"] = "right"
    min_confidence: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.3


class AdaptationSection(_Section):
    """f() tuning (``handover.task.user_adaptation``)."""

    method: Literal["fast", "lab"] = "fast"
    lambda_w: NonNegative = 0.05 / 0.95


# Places on the table for the paper's objects, reachable by both arms from their home.
DEFAULT_OBJECTS = {
    "fanuc_lrmate200id7l": {"drill": ObjectPlace(position=(0.45, -0.35, 0.12))},
    "kinova_gen3_7dof": {"workpiece": ObjectPlace(position=(0.45, -0.30, 0.12))},
}


class TaskConfig(_Section):
    """The handover task of one robot: home, objects, rates, thresholds, g() and f()."""

    home: tuple[float, ...] | None = None
    default_object: str | None = None
    objects: dict[str, ObjectPlace] = {}
    rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=200.0)] = 30.0
    intention_hold_s: NonNegative = 0.5
    grasp_s: NonNegative = 0.6
    release_s: NonNegative = 0.6
    take_radius_m: Positive = 0.08
    take_hold_s: NonNegative = 0.3
    take_timeout_s: Positive = 20.0
    return_timeout_s: Positive | None = None
    goal_refresh_m: Positive = 0.05        # the hand moved this far: new delivery goal ...
    take_reach_m: Positive = 0.30          # ... unless it closes in on the tool within this
    clearance_step_m: Positive = 0.03      # delivery point moved out by this per try ...
    clearance_max_m: NonNegative = 0.15    # ... up to this, until the arm keeps the margin
    contact_clear_m: Positive = 0.15       # leaving the hand: contact mode ends this far away
    hand_window: Annotated[int, msgspec.Meta(ge=1, le=100)] = 10
    human_max_age_s: Positive = 0.5         # older frames are not used for goals
    speed_scale: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 1.0
    gripper_closed_output: bool = True
    lighting: LightingSection = LightingSection()
    adaptation: AdaptationSection = AdaptationSection()


def load_task_config(profile_path: str | Path) -> TaskConfig:
    """The ``[task]`` section of a profile file (defaults when absent); errors name the
    file, the line and the field (``task.lighting.lam[1]``) as ``load_profile``'s do."""
    path = Path(profile_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read the profile: {exc.strerror}", path=str(path)) from None
    document = parse(text, path=str(path))
    return convert(document.get("task", {}), TaskConfig, text, path=str(path), at=("task",))
