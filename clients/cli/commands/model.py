"""``handover model info|fk|distance``: inspect the robot models from the shell.

    handover model info fanuc_lrmate200id7l [--json]
    handover model fk kinova_gen3_7dof --q 0,0.3,0,1.2,0,0.5,0 [--frame tcp] [--json]
    handover model distance fanuc_lrmate200id7l --q 0,0,0,0,0,0 --human person.json [--k 3] [--json]
    handover model compile [--json]

Joint angles in radians, positions in metres, in the robot's base_link frame.
"""

from __future__ import annotations

import argparse
import json

from handover.errors import ValidationError

NAME = "model"
HELP = ("robot and human models: joints, limits, capsules, forward kinematics, distance; "
        "compile the control kernels")


def _add_common(p: argparse.ArgumentParser, with_q: bool) -> None:
    p.add_argument("robot", help="robot id: fanuc_lrmate200id7l or kinova_gen3_7dof")
    p.add_argument("--capsules", default="full", help="capsule set (default: full)")
    p.add_argument("--tool", default="default", help="tool: default or none (default: default)")
    if with_q:
        p.add_argument("--q", required=True, help="joint angles in rad, comma separated")
    p.add_argument("--json", action="store_true", help="print JSON")


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="model_command", metavar="SUBCOMMAND")
    sub.required = True
    info = sub.add_parser("info", help="joints, limits, frames, capsules, tool")
    _add_common(info, with_q=False)
    fk = sub.add_parser("fk", help="pose of a frame at q")
    _add_common(fk, with_q=True)
    fk.add_argument("--frame", default=None, help="frame name (default: the TCP)")
    dist = sub.add_parser("distance", help="robot-human capsule distance at q")
    _add_common(dist, with_q=True)
    dist.add_argument("--human", required=True, help="human file (JSON: layout + keypoints)")
    dist.add_argument("--k", type=int, default=1, help="number of closest pairs (default: 1)")
    compile_ = sub.add_parser("compile", help="compile every control kernel into numba's cache "
                              "(once after install: processes then start in ~0.5 s, not ~11 s)")
    compile_.add_argument("--json", action="store_true", help="print JSON")


def parse_q(text: str):
    """'0.1, -0.2, ...' -> array; a clear error for anything that is not a number."""
    import numpy as np
    parts = [p.strip() for p in text.split(",")]
    try:
        return np.array([float(p) for p in parts])
    except ValueError as exc:
        raise ValidationError(f"--q must be comma-separated numbers in rad, got '{text}'",
                              field="q", value=text, allowed="numbers") from exc


def _load(args: argparse.Namespace):
    from handover.models import load_robot
    return load_robot(args.robot, capsule_set=args.capsules, tool=args.tool)


def _info(args: argparse.Namespace) -> tuple[dict, str]:
    robot = _load(args)
    info = robot.info()
    lines = [f"{info['title']} ({info['id']}), {info['nq']} joints"]
    for j in info["joints"]:
        lim = "continuous" if j["lower"] is None else f"[{j['lower']:+.4f}, {j['upper']:+.4f}] rad"
        lines.append(f"  {j['name']:<8} {lim:<28} v {j['v_max']:.4f} rad/s  a {j['a_max']:.4f} "
                     f"rad/s^2  j {j['j_max']:.1f} rad/s^3")
    lines.append(f"frames: {', '.join(info['frames'])} (TCP: {info['ee_frame']})")
    lines.append(f"capsules ({info['capsule_set']}): {info['capsule_source']}")
    for c in info["capsules"]:
        lines.append(f"  {c['name']:<24} on {c['link']:<24} p0 {c['p0']} p1 {c['p1']} r {c['radius']}")
    tool = info["tool"]
    lines.append(f"tool: {tool['name']} on {tool['parent_frame']}, TCP {tool['tcp_xyz']}" if tool else "tool: none")
    return info, "\n".join(lines)


def _fk(args: argparse.Namespace) -> tuple[dict, str]:
    import numpy as np
    robot = _load(args)
    q = robot.check_q(parse_q(args.q), what="q")
    frame = args.frame or robot.ee_frame
    robot.frame_id(frame)
    data = robot.make_data()
    data.update(q)
    R, p = data.frame_pose(frame)
    out = {"robot": robot.id, "frame": frame, "q": q.tolist(), "position": p.tolist(),
           "rotation": R.tolist()}
    text = (f"{frame} at q = {np.round(q, 6).tolist()}:\n  position [m]  {np.round(p, 6).tolist()}\n"
            + "\n".join(f"  R[{i}]         {np.round(R[i], 6).tolist()}" for i in range(3)))
    return out, text


def _distance(args: argparse.Namespace) -> tuple[dict, str]:
    import numpy as np

    from handover.models import load_human_file, robot_human_distance
    robot = _load(args)
    q = robot.check_q(parse_q(args.q), what="q")
    if args.k < 1:
        raise ValidationError(f"--k must be >= 1, got {args.k}", field="k", value=args.k, allowed=">= 1")
    human = load_human_file(args.human)
    if len(human) == 0:
        raise ValidationError(f"{args.human}: no human capsule could be built (parts absent: "
                              f"{', '.join(human.absent)})", field="keypoints", value=args.human)
    data = robot.make_data()
    data.update(q)
    res = robot_human_distance(data, human, k=args.k)
    pairs = [{"robot_capsule": robot.capsules[p.robot_capsule].name,
              "human_capsule": human.names[p.human_capsule], "distance": p.distance,
              "p_robot": p.p_robot.tolist(), "p_human": p.p_human.tolist(),
              "normal": p.normal.tolist(), "gradient": p.gradient.tolist()} for p in res.pairs]
    out = {"robot": robot.id, "q": q.tolist(), "min_distance": res.min_distance, "pairs": pairs,
           "human_capsules": list(human.names), "human_absent": list(human.absent)}
    lines = [f"min distance {res.min_distance:.4f} m ({len(robot.capsules)} robot x {len(human)} human capsules)"]
    for p in pairs:
        lines.append(f"  {p['robot_capsule']} - {p['human_capsule']}: {p['distance']:.4f} m, "
                     f"gradient {np.round(p['gradient'], 4).tolist()} m/rad")
    if human.absent:
        lines.append(f"absent human parts: {', '.join(human.absent)}")
    return out, "\n".join(lines)


def _compile(args: argparse.Namespace) -> tuple[dict, str]:
    import dataclasses

    from handover.control.precompile import compile_kernels
    cache = compile_kernels()
    return dataclasses.asdict(cache), cache.summary()


def run(args: argparse.Namespace) -> int:
    handler = {"info": _info, "fk": _fk, "distance": _distance,
               "compile": _compile}[args.model_command]
    out, text = handler(args)
    print(json.dumps(out, indent=2) if args.json else text)
    return 0
