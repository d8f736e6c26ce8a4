"""Write the robot data files under ``models/data/`` from the published figures.

Every number here is transcribed from the project's reference (``robots.json`` /
``robots.md`` and ``algorithms.md`` of the shared reference set), which in turn cites the
upstream sources named next to each table. The product vendors no URDF, xacro or mesh:
this script is the only writer of ``models/data/*.urdf`` and ``models/data/*.json``, and a
test checks that the committed files are exactly what it writes.

    python -m handover.models.make_data          # rewrite the files
    python -m handover.models.make_data --check  # exit 1 if a file differs
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from xml.sax.saxutils import quoteattr

DATA_DIR = Path(__file__).with_name("data")

# --------------------------------------------------------------------------- FANUC
FANUC_ID = "fanuc_lrmate200id7l"
FANUC_SOURCE = (
    "ros-industrial/fanuc melodic-devel 8fee5e3, fanuc_lrmate200id_support/urdf/"
    "lrmate200id7l_macro.xacro (last changed f5eaff9, 2020-08-07); limits per FANUC LR Mate "
    "200iD Operator's Manual B-83494EN/03 as stated in package.xml. /7L lengths (joint_3 z "
    "0.440, joint_5 x 0.420) and /7L speeds, not the base 200iD's.")

# (name, parent, child, xyz, rpy, axis, lower, upper, velocity) -- robots.md section 1.
FANUC_JOINTS = [
    ("joint_1", "base_link", "link_1", (0, 0, 0.330), (0, 0, 0), (0, 0, 1), -2.96706, 2.96706, 6.457718),
    ("joint_2", "link_1", "link_2", (0.050, 0, 0), (0, 0, 0), (0, 1, 0), -1.745329, 2.530727, 5.410521),
    ("joint_3", "link_2", "link_3", (0, 0, 0.440), (0, 0, 0), (0, -1, 0), -1.22173, 3.717551, 7.15585),
    ("joint_4", "link_3", "link_4", (0, 0, 0.035), (0, 0, 0), (-1, 0, 0), -3.316126, 3.316126, 9.599311),
    ("joint_5", "link_4", "link_5", (0.420, 0, 0), (0, 0, 0), (0, -1, 0), -2.181662, 2.181662, 9.512044),
    ("joint_6", "link_5", "link_6", (0.080, 0, 0), (0, 0, 0), (-1, 0, 0), -6.283185, 6.283185, 17.453293),
]
# (name, parent, child, xyz, rpy) -- fixed frames of the ROS-I description.
FANUC_FIXED = [
    ("base_link-base", "base_link", "base", (0, 0, 0.330), (0, 0, 0)),
    ("link_6-flange", "link_6", "flange", (0, 0, 0), (0, 0, 0)),
    ("flange-tool0", "flange", "tool0", (0, 0, 0), (math.pi, -math.pi / 2, 0)),
]


def _deg(values: list[float]) -> list[float]:
    return [round(math.radians(v), 6) for v in values]


FANUC_LIMITS = {
    "v_max": [j[8] for j in FANUC_JOINTS],
    "v_max_source": "URDF velocity limits (370/310/410/550/545/1000 deg/s, /7L values)",
    # CMU Stream_Motion_Controller src/Robot.cpp Setup(): qdd_max, qddd_max in deg/s^2, deg/s^3.
    "a_max": _deg([770, 645, 1025, 2022, 2128, 1785]),
    "a_max_source": "CMU Stream_Motion_Controller Robot.cpp qdd_max = [770, 645, 1025, 2022, "
                    "2128, 1785] deg/s^2 (no published FANUC figure exists)",
    "j_max": _deg([3211, 2690, 5125, 14868, 16632, 6377]),
    "j_max_source": "CMU Stream_Motion_Controller Robot.cpp qddd_max = [3211, 2690, 5125, "
                    "14868, 16632, 6377] deg/s^3 (no published FANUC figure exists)",
}

FANUC_CAPSULE_SETS = {
    "full": {
        "source": "mesh-derived: bounding capsules of the ROS-I collision STLs of the /7L "
                  "(every vertex inside, axis by minimum volume, rounded outward); covers every "
                  "link; excludes cables, dress-out and the tool (robots.md 3.1 B)",
        "capsules": [
            ("base_link", "base_link", (0, 0, 0), (0, 0, 0.10), 0.13),
            ("link_1", "link_1", (0.04, 0, -0.12), (0.04, 0, 0), 0.132),
            ("link_2", "link_2", (-0.01, 0, 0.02), (-0.01, 0, 0.44), 0.125),
            ("link_3", "link_3", (-0.015, 0, 0.013), (0.06, 0, 0.013), 0.095),
            ("link_4", "link_4", (0.10, 0, 0), (0.42, 0, 0), 0.072),
            ("link_5", "link_5", (0, 0, 0), (0.05, 0, 0), 0.055),
            ("link_6", "link_6", (-0.005, 0, 0), (0, 0, 0), 0.025),
        ],
    },
    "cmu": {
        "source": "published: intelligent-control-lab/Human-Robot-Handover Robot/robot_property.m "
                  "(GPL-2) and Stream_Motion_Controller src/Robot.cpp, converted from DH to URDF "
                  "link frames; link_1, link_3, link_6 and the base are unmodelled (robots.md 3.1 A)",
        "capsules": [
            ("upper_arm", "link_2", (0, 0, 0.04), (0, 0, 0.44), 0.13),
            ("forearm", "link_4", (0.02, 0, 0), (0.42, 0, 0), 0.068),
            ("wrist", "link_5", (-0.01, 0, 0), (0.20, 0, 0), 0.10),
        ],
    },
}

FANUC_TOOLS = {
    "default": {
        "name": "gripper_230mm",
        "parent_frame": "tool0",
        "tcp_xyz": (0, 0, 0.23),
        "tcp_rpy": (0, 0, 0),
        "capsule": ("tool", "tool0", (0, 0, 0), (0, 0, 0.23), 0.06),
        "source": "TCP 0.23 m past the flange along flange +x (= tool0 z) as on CMU's handover "
                  "rig (Human-Robot-Handover robot_property.m, d6 = -0.08 - 0.23). The capsule "
                  "radius 0.06 m is an ASSUMPTION (a Robotiq 2F-85-sized body, robots.md 3.2): "
                  "measure the gripper actually mounted",
    },
}

# --------------------------------------------------------------------------- Gen3
GEN3_ID = "kinova_gen3_7dof"
GEN3_SOURCE = (
    "Kinovarobotics/ros2_kortex 1fdbef3, kortex_description/arms/gen3/7dof/urdf/gen3_macro.xacro "
    "(use_external_cable:=false: joints 1/3/5/7 continuous); J2/J4/J6 limits per the Gen3 User "
    "Guide (ros2_kortex PR #241). The rpy values 3.1416 / 1.5708 are the xacro's own literals.")

GEN3_JOINTS = [
    ("joint_1", "base_link", "shoulder_link", (0, 0, 0.15643), (3.1416, 0, 0), None, None, 1.3963),
    ("joint_2", "shoulder_link", "half_arm_1_link", (0, 0.005375, -0.12838), (1.5708, 0, 0), -2.24, 2.24, 1.3963),
    ("joint_3", "half_arm_1_link", "half_arm_2_link", (0, -0.21038, -0.006375), (-1.5708, 0, 0), None, None, 1.3963),
    ("joint_4", "half_arm_2_link", "forearm_link", (0, 0.006375, -0.21038), (1.5708, 0, 0), -2.57, 2.57, 1.3963),
    ("joint_5", "forearm_link", "spherical_wrist_1_link", (0, -0.20843, -0.006375), (-1.5708, 0, 0), None, None, 1.2218),
    ("joint_6", "spherical_wrist_1_link", "spherical_wrist_2_link", (0, 0.00017505, -0.10593), (1.5708, 0, 0), -2.09, 2.09, 1.2218),
    ("joint_7", "spherical_wrist_2_link", "bracelet_link", (0, -0.10593, -0.00017505), (-1.5708, 0, 0), None, None, 1.2218),
]
GEN3_FIXED = [
    ("end_effector", "bracelet_link", "end_effector_link", (0, 0, -0.061525), (math.pi, 0, 0)),
]

GEN3_LIMITS = {
    "v_max": [j[7] for j in GEN3_JOINTS],
    "v_max_source": "URDF velocity limits (kortex_description gen3_macro.xacro)",
    "a_max": [1.0, 1.0, 1.0, 1.0, 10.0, 10.0, 10.0],
    "a_max_source": "kortex_driver config/joint_limits.yaml max_acceleration",
    "j_max": [400.0] * 7,
    "j_max_source": "JakobThumm/sara-shield kinova3 failsafe j_max = 400 rad/s^3",
}

_SARA = "published: JakobThumm/sara-shield safety_shield/config/robot_parameters_kinova3.yaml (GPL-3), checked to contain the kortex meshes"
_GEN3_SARA_CAPSULES = [
    ("shoulder_link", "shoulder_link", (7e-05, 0.01283, -0.02639), (-7e-05, -0.01283, -0.14361), 0.06431),
    ("half_arm_1_link", "half_arm_1_link", (0.0, 0.03414, -0.02437), (0.0, -0.20414, 0.00437), 0.06007),
    ("half_arm_2_link", "half_arm_2_link", (0.00019, 0.00824, -0.03034), (-0.00019, -0.00824, -0.22966), 0.06045),
    ("forearm_link", "forearm_link", (7e-05, -0.1943, -0.00258), (-7e-05, 0.0243, -0.02742), 0.05039),
    ("spherical_wrist_1_link", "spherical_wrist_1_link", (0.0051, 0.00737, -0.02674), (0.0049, -0.01737, -0.11326), 0.05236),
    ("spherical_wrist_2_link", "spherical_wrist_2_link", (0.00024, -0.08739, 0.00594), (-0.00024, 0.00739, -0.02594), 0.05634),
]
_GEN3_BASE = ("base_link", "base_link", (0, 0, 0), (0, 0, 0.165), 0.055)
_GEN3_BRACELET = ("bracelet_link", "bracelet_link", (0, 0, -0.02), (0, 0, -0.065), 0.041)
_GEN3_BRACELET_VISION = ("bracelet_link", "bracelet_link", (0, -0.062, -0.04), (0, 0, -0.04), 0.053)

GEN3_CAPSULE_SETS = {
    "full": {
        "source": f"links 1-6 {_SARA}; base_link and the no-vision bracelet_link mesh-derived "
                  "from the kortex meshes, every vertex inside (robots.md 3.2)",
        "capsules": [_GEN3_BASE, *_GEN3_SARA_CAPSULES, _GEN3_BRACELET],
    },
    "full_vision": {
        "source": f"as 'full' but with the vision-module bracelet (mesh-derived); links 1-6 {_SARA}",
        "capsules": [_GEN3_BASE, *_GEN3_SARA_CAPSULES, _GEN3_BRACELET_VISION],
    },
    "sara": {
        "source": f"links 1-6 only, {_SARA}; base and bracelet unmodelled",
        "capsules": list(_GEN3_SARA_CAPSULES),
    },
    "mesh": {
        "source": "mesh-derived tight fit of every link (robots.json capsules_mesh_derived_all_links, "
                  "no-vision bracelet), r 0.041-0.056; agrees with intelligent-control-lab/spark "
                  "sphere decompositions",
        "capsules": [
            ("base_link", "base_link", (-0.004, 0, 0), (-0.004, 0, 0.164), 0.053),
            ("shoulder_link", "shoulder_link", (0, -0.007, -0.129), (0, -0.007, -0.017), 0.056),
            ("half_arm_1_link", "half_arm_1_link", (0, 0.001, -0.028), (0, -0.218, -0.002), 0.053),
            ("half_arm_2_link", "half_arm_2_link", (0, -0.004, -0.216), (0, -0.004, -0.022), 0.054),
            ("forearm_link", "forearm_link", (0, 0.003, -0.02), (0, -0.204, 0.003), 0.05),
            ("spherical_wrist_1_link", "spherical_wrist_1_link", (0, -0.01, -0.107), (0, -0.01, -0.014), 0.047),
            ("spherical_wrist_2_link", "spherical_wrist_2_link", (0, 0, -0.03), (0.001, -0.104, 0.006), 0.046),
            ("bracelet_link", "bracelet_link", (0, -0.001, -0.064), (0, -0.001, -0.02), 0.041),
        ],
    },
}

GEN3_TOOLS = {
    "default": {
        "name": "robotiq_2f_85",
        "parent_frame": "end_effector_link",
        "tcp_xyz": (0, 0, 0.12),
        "tcp_rpy": (0, 0, 0),
        "capsule": ("tool", "end_effector_link", (0, 0, 0.02), (0, 0, 0.13), 0.06),
        "source": "TCP = ROS1 kortex_description tool_frame for the Robotiq 2F-85 (+0.120 m along "
                  "end_effector_link z). Capsule: ASSUMPTION from robots.md 3.2 (base mesh fits "
                  "r 0.043 over z 0-0.09; r 0.06 allows for the fingers); check on the gripper",
    },
}

# --------------------------------------------------------------------------- human
HUMAN_SOURCE = (
    "Grouping: intelligent-control-lab/Human-Robot-Handover demo.m (Kinect v2, 10 capsules) plus "
    "hands (robots.md 3.3); default radii = the robots.json selection among CMU human_cap.m, "
    "SaRA-shield (DIN 33402-2:2020 95th percentile) and rai human_simple; no sensor margin "
    "included (add it with HumanCapsules.with_radius_margin)")
# part: (default radius m, where it comes from and the alternatives)
HUMAN_PARTS = {
    "head": (0.12, "robots.json default (alternatives: CMU 0.20, SaRA/DIN 0.217, CMU Kinect mode 0.10)"),
    "torso": (0.22, "robots.json default (CMU 0.25, SaRA/DIN 0.217, CMU Kinect mode 0.10)"),
    "upper_arm_left": (0.10, "CMU handover 0.10 = SaRA/DIN 0.10 (CMU template 0.07)"),
    "upper_arm_right": (0.10, "CMU handover 0.10 = SaRA/DIN 0.10 (CMU template 0.07)"),
    "forearm_left": (0.07, "CMU 10-capsule template 0.07 (CMU handover 0.10, SaRA/DIN 0.066)"),
    "forearm_right": (0.07, "CMU 10-capsule template 0.07 (CMU handover 0.10, SaRA/DIN 0.066)"),
    "hand_left": (0.08, "robots.json default (SaRA/DIN hand length 0.103)"),
    "hand_right": (0.08, "robots.json default (SaRA/DIN hand length 0.103)"),
    "thigh_left": (0.10, "CMU 10-capsule template 0.10"),
    "thigh_right": (0.10, "CMU 10-capsule template 0.10"),
    "shin_left": (0.08, "CMU 10-capsule template 0.08 (CMU Kinect mode 0.10)"),
    "shin_right": (0.08, "CMU 10-capsule template 0.08 (CMU Kinect mode 0.10)"),
}
# Layouts without a hand-tip keypoint: the hand capsule runs this far past the wrist along
# the forearm direction (robots.md 3.3: "extrapolate about 0.10 m past the wrist").
HAND_EXTRAPOLATION_M = 0.10


def human_json() -> dict:
    return {
        "written_by": "handover.models.make_data (do not edit by hand)",
        "source": HUMAN_SOURCE,
        "hand_extrapolation_m": HAND_EXTRAPOLATION_M,
        "parts": {name: {"radius": r, "source": src} for name, (r, src) in HUMAN_PARTS.items()},
    }


ROBOTS = {
    FANUC_ID: {
        "title": "FANUC LR Mate 200iD/7L",
        "source": FANUC_SOURCE,
        "joints": FANUC_JOINTS,
        "fixed": FANUC_FIXED,
        "limits": FANUC_LIMITS,
        "capsule_sets": FANUC_CAPSULE_SETS,
        "tools": FANUC_TOOLS,
        "published_frames": {
            "flange_at_zero_in_base_link": [0.550, 0.0, 0.805],
        },
    },
    GEN3_ID: {
        "title": "Kinova Gen3 7-DoF",
        "source": GEN3_SOURCE,
        "joints": [(*j[:5], (0, 0, 1), *j[5:]) for j in GEN3_JOINTS],
        "fixed": GEN3_FIXED,
        "limits": GEN3_LIMITS,
        "capsule_sets": GEN3_CAPSULE_SETS,
        "tools": GEN3_TOOLS,
        "published_frames": {
            "end_effector_link_at_zero_in_base_link": [0.0, -0.0249, 1.1874],
        },
    },
}


# --------------------------------------------------------------------------- writers
def _vec(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def urdf_text(robot_id: str) -> str:
    """The URDF of one robot: kinematics and limits only (no meshes, no inertia)."""
    spec = ROBOTS[robot_id]
    links = []
    for joint in spec["joints"]:
        for link in (joint[1], joint[2]):
            if link not in links:
                links.append(link)
    for fixed in spec["fixed"]:
        if fixed[2] not in links:
            links.append(fixed[2])
    out = ['<?xml version="1.0"?>',
           f"<!-- {spec['title']}: written by handover.models.make_data; do not edit. -->",
           "<!-- Source: " + spec["source"].replace("--", "-") + " -->",
           f'<robot name="{robot_id}">']
    out += [f'  <link name="{name}"/>' for name in links]
    for name, parent, child, xyz, rpy, axis, lower, upper, velocity in spec["joints"]:
        kind = "continuous" if lower is None else "revolute"
        out.append(f'  <joint name="{name}" type="{kind}">')
        out.append(f'    <parent link="{parent}"/>')
        out.append(f'    <child link="{child}"/>')
        out.append(f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>')
        out.append(f'    <axis xyz="{_vec(axis)}"/>')
        if kind == "revolute":
            out.append(f'    <limit lower="{lower!r}" upper="{upper!r}" effort="0" velocity="{velocity!r}"/>')
        else:
            out.append(f'    <limit effort="0" velocity="{velocity!r}"/>')
        out.append("  </joint>")
    for name, parent, child, xyz, rpy in spec["fixed"]:
        out.append(f"  <joint name={quoteattr(name)} type=\"fixed\">")
        out.append(f'    <parent link="{parent}"/>')
        out.append(f'    <child link="{child}"/>')
        out.append(f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>')
        out.append("  </joint>")
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _capsule_json(cap) -> dict:
    name, link, p0, p1, radius = cap
    return {"name": name, "link": link, "p0": [float(v) for v in p0],
            "p1": [float(v) for v in p1], "radius": float(radius)}


def robot_json(robot_id: str) -> dict:
    """Limits, capsule sets and tools of one robot, each with its source."""
    spec = ROBOTS[robot_id]
    tools = {}
    for key, tool in spec["tools"].items():
        tools[key] = {**{k: v for k, v in tool.items() if k != "capsule"},
                      "tcp_xyz": [float(v) for v in tool["tcp_xyz"]],
                      "tcp_rpy": [float(v) for v in tool["tcp_rpy"]],
                      "capsule": _capsule_json(tool["capsule"])}
    return {
        "robot": robot_id,
        "title": spec["title"],
        "written_by": "handover.models.make_data (do not edit by hand)",
        "source": spec["source"],
        "urdf": f"{robot_id}.urdf",
        "limits": spec["limits"],
        "capsule_sets": {
            key: {"source": cs["source"], "capsules": [_capsule_json(c) for c in cs["capsules"]]}
            for key, cs in spec["capsule_sets"].items()},
        "tools": tools,
        "published_frames": spec["published_frames"],
    }


def expected_files() -> dict[str, str]:
    files = {}
    for robot_id in ROBOTS:
        files[f"{robot_id}.urdf"] = urdf_text(robot_id)
        files[f"{robot_id}.json"] = json.dumps(robot_json(robot_id), indent=1) + "\n"
    files["human.json"] = json.dumps(human_json(), indent=1) + "\n"
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args(argv)
    stale = []
    for name, text in expected_files().items():
        path = DATA_DIR / name
        if args.check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
        else:
            path.write_text(text, encoding="utf-8")
    if stale:
        print("stale data files: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
