"""``handover adapt ROBOT --scene FILE``: f() offline, for tuning the user adaptation.

The scene is the human file of ``handover model distance`` (``layout``, ``keypoints``,
optional ``radii``, ``missing``) plus ``"goal": [x, y, z]`` (the delivery position of the
TCP, base frame, m) and optionally ``"q0"`` (IK seed, rad; default: the robot's home) and
``"orientation"`` (3x3 rotation the nominal IK should meet, rows). Prints the nominal and
adapted configurations, their distances to the person, the TCP position error and the
solve time; ``--method both`` runs the fast solver and the lab procedure side by side.

    handover adapt fanuc_lrmate200id7l --scene scene.json --json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec

from handover.errors import ConfigError, ValidationError

NAME = "adapt"
HELP = "user adaptation f(): adapted joint goal for a goal next to a person (offline tuning)"

_Vec3 = tuple[float, float, float]


class Scene(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The scene file (see the module docstring)."""

    layout: str
    keypoints: dict[str, _Vec3 | None] | list[_Vec3 | None]
    goal: _Vec3
    q0: list[float] | None = None
    orientation: tuple[_Vec3, _Vec3, _Vec3] | None = None
    radii: dict[str, float] | None = None
    missing: str = "drop"
    frame: str = "base_link"
    comment: str = ""


def load_scene(path: str | Path) -> Scene:
    path = Path(path)
    try:
        return msgspec.json.decode(path.read_bytes(), type=Scene)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"scene file: {exc}", path=str(path)) from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"scene file is not valid JSON: {exc}", path=str(path)) from None


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("robot", help="robot id: fanuc_lrmate200id7l or kinova_gen3_7dof")
    parser.add_argument("--scene", required=True, help="scene JSON (human file + goal)")
    parser.add_argument("--method", choices=("fast", "lab", "both"), default="fast")
    parser.add_argument("--lambda-w", type=float, default=None,
                        help="orientation weight lambda_w in m/rad (default 0.05/0.95)")
    parser.add_argument("--hand", choices=("right", "left"), default="right",
                        help="the receiving hand, whose arm the tool may approach")
    parser.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from handover.bench.adapt import HOME
    from handover.models import human_from_keypoints, load_robot
    from handover.task.user_adaptation import (AdaptParams, build_adaptation,
                                               solve_adaptation, solve_lab_procedure)

    robot = load_robot(args.robot)
    scene = load_scene(args.scene)
    if scene.frame != "base_link":
        raise ValidationError(f"scene frame must be base_link, got '{scene.frame}'",
                              field="frame", value=scene.frame, allowed="base_link")
    human = human_from_keypoints(scene.layout, scene.keypoints, radii=scene.radii,
                                 missing=scene.missing)
    overrides = {} if args.lambda_w is None else {"lambda_w": args.lambda_w}
    arm = tuple(f"{part}_{args.hand}" for part in ("hand", "forearm", "upper_arm"))
    params = AdaptParams(tool_contact_parts=arm, **overrides)
    q0 = scene.q0 if scene.q0 is not None else HOME[robot.id]
    problem = build_adaptation(robot, human, scene.goal, q0=q0, params=params,
                               orientation=None if scene.orientation is None
                               else np.array(scene.orientation))
    results = []
    if args.method in ("fast", "both"):
        results.append(solve_adaptation(problem))
    if args.method in ("lab", "both"):
        results.append(solve_lab_procedure(problem))
    out = {"robot": robot.id, "goal": list(scene.goal),
           **results[0].to_json()} if len(results) == 1 else \
        {"robot": robot.id, "goal": list(scene.goal), "fast": results[0].to_json(),
         "lab": results[1].to_json()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for r in results:
            print(f"{r.method}: d {r.d_nominal * 1e3:.1f} -> {r.d_adapted * 1e3:.1f} mm, "
                  f"TCP error {r.position_error_m * 1e3:.3f} mm, orientation change "
                  f"{r.orientation_error_rad:.3f} rad, {r.solve_s * 1e3:.1f} ms "
                  f"({r.iterations} iterations, {r.stop_reason})")
            print(f"  q_nominal {np.round(r.q_nominal, 4).tolist()}")
            print(f"  q_adapted {np.round(r.q_adapted, 4).tolist()}")
    return 0
