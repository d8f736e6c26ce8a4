"""Robot and human models: URDF and capsule data, kinematics on Pinocchio, capsule distance.

The public API (see docs/models.md):

    robot = load_robot("fanuc_lrmate200id7l")          # frozen, shared by threads
    data = robot.make_data()                           # per-thread scratch
    data.update(q, dq)                                 # one FK pass + capsule placement
    human = load_human_file("person.json")             # or human_from_keypoints(...)
    res = robot_human_distance(data, human, k=3)       # d(q, E), witnesses, n^T J
"""

from handover.models.distance import (DistanceResult, PairWitness, capsule_distances,
                                      robot_human_distance, segment_closest_points)
from handover.models.human import (LAYOUTS, PART_NAMES, HumanCapsules, default_radii,
                                   human_from_keypoints, load_human_file)
from handover.models.ik import IKResult, solve_ik
from handover.models.kinematics import RobotData, orientation_error
from handover.models.robot import ROBOT_IDS, RobotModel, load_robot
from handover.models.tool import CapsuleSpec, ToolSpec

__all__ = [
    "ROBOT_IDS", "RobotModel", "RobotData", "CapsuleSpec", "ToolSpec", "load_robot",
    "HumanCapsules", "human_from_keypoints", "load_human_file", "LAYOUTS", "PART_NAMES",
    "default_radii", "robot_human_distance", "DistanceResult", "PairWitness",
    "capsule_distances", "segment_closest_points", "solve_ik", "IKResult", "orientation_error",
]
