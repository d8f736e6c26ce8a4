"""A simulated person driven by a scenario timeline, seen through a noisy sensor.

The body is a stick figure scaled by height (segment lengths as fractions of body height,
the usual anthropometric proportions, documented in docs/task.md); arms are placed by a
two-link inverse kinematics with the elbow hanging down and out. The timeline's actions
(task/scenario.py) change a ``Pose``; between two poses the keypoints blend with a
smoothstep over ``TRANSITION_S``; walks move the feet linearly at the given speed (a step
in speed at either end) and the posture blends on top.

The sensor model is the paper's (Table 1): i.i.d. Gaussian noise per frame with the
per-axis std of the chosen sensor and lighting, applied in the *camera* axes (x right,
y down, z along the optical axis = depth) and rotated into the base frame, plus, mostly in
the dark, dropouts (a keypoint missing) and false detections (an arm keypoint thrown
10-40 cm off with a low confidence). ``expected_std_base()`` is what the 10-frame std of a
still keypoint should converge to, which is what the E1 test compares g() against.

Given the robot's tool point (``tool``: a callable of time, e.g. the perception process's
``RobotToolPoint``), the person reacts: a ``take`` waits until the robot has brought the
tool to the hand and it rests there, then closes the hand on it where the planner looks
for the grasp; a ``hand_back`` is held out until the robot's gripper closes on the object
at the hand (``gripper``: the gripper state the robot reports) or, without a gripper
source, until the tool has stopped at the hand long enough to close. The timeline is then
resolved as time goes on (``_Timeline``); without ``tool`` it is fixed when the person is
made, and every call is pure.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from handover.task import scenario as sc
from handover.task.skeleton import SkeletonFrame, keypoint_names, wrist_name

__all__ = ["SimulatedPerson", "Pose", "SensorModel", "sensor_model", "TABLE1_STD_M",
           "camera_rotation", "TRANSITION_S", "ToolSource", "GripperSource", "PersonEvent",
           "HAND_SPEED_MPS"]

# The robot's tool point (base frame, m) at scenario time t, None while unknown.
ToolSource = Callable[[float], "np.ndarray | None"]
# The robot's gripper at scenario time t: True closed, False open, None while unknown or
# moving between the two (the state ``proto.RobotState.gripper`` reports).
GripperSource = Callable[[float], "bool | None"]

# Paper Table 1: std of the detected right wrist over 10 frames, camera axes X/Y/Z, in m.
TABLE1_STD_M = {
    ("kinect_v2", "bright"): (0.0031, 0.0076, 0.0057),
    ("kinect_v2", "dark"): (0.0027, 0.0058, 0.0042),
    ("realsense_openpose", "bright"): (0.0010, 0.0040, 0.0075),
    ("realsense_openpose", "dark"): (0.0098, 0.0608, 0.1069),
}

TRANSITION_S = 0.8  # seconds a posture change takes (smoothstep), shorter actions go faster


@dataclass(frozen=True)
class SensorModel:
    """Noise of one sensor in one lighting: per-axis std in camera axes, rates per frame."""

    std_cam: tuple[float, float, float]
    dropout_rate: float          # probability a keypoint is missing in a frame
    false_detection_rate: float  # probability per frame that one arm keypoint is wrong
    confidence: tuple[float, float]  # mean, std of the reported confidence


_RATES = {  # (dropout, false detection, confidence mean, confidence std); docs/task.md
    ("kinect_v2", "bright"): (0.002, 0.0, 0.95, 0.02),
    ("kinect_v2", "dark"): (0.005, 0.0, 0.92, 0.03),
    ("realsense_openpose", "bright"): (0.005, 0.002, 0.85, 0.05),
    ("realsense_openpose", "dark"): (0.05, 0.03, 0.55, 0.10),
}


def sensor_model(sensor: str, lighting: str, noise: sc.Noise | None = None) -> SensorModel:
    """The Table-1 model of ``sensor`` in ``lighting``, with a scenario's overrides."""
    drop, false, c_mean, c_std = _RATES[(sensor, lighting)]
    std = TABLE1_STD_M[(sensor, lighting)]
    if noise is not None:
        std = noise.std_m if noise.std_m is not None else std
        drop = noise.dropout_rate if noise.dropout_rate is not None else drop
        false = noise.false_detection_rate if noise.false_detection_rate is not None else false
    return SensorModel(tuple(std), drop, false, (c_mean, c_std))


def camera_rotation(position, look_at) -> np.ndarray:
    """R_base_cam: columns are the camera's x (right), y (down), z (optical axis) in base."""
    z = np.asarray(look_at, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:          # looking straight down or up
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# ------------------------------------------------------------------ the body
@dataclass(frozen=True)
class Arm:
    """An arm: hanging (``wrist`` None) or with the wrist at a base-frame point.

    ``hand_dir`` is the direction wrist -> fingertips (None: along the forearm).
    """

    wrist: tuple[float, float, float] | None = None
    hand_dir: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Pose:
    """Everything that decides where the keypoints are at one instant."""

    xy: tuple[float, float]
    facing: tuple[float, float]      # a point the person faces
    height: float
    floor_z: float
    lean_m: float = 0.0
    right: Arm = field(default_factory=Arm)
    left: Arm = field(default_factory=Arm)
    visible: bool = True

    def arm(self, side: str) -> Arm:
        return self.right if side == "right" else self.left

    def with_arm(self, side: str, arm: Arm) -> Pose:
        return replace(self, **{side: arm})

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward, right) horizontal unit vectors of the person in the base frame."""
        f = np.array([self.facing[0] - self.xy[0], self.facing[1] - self.xy[1], 0.0])
        f /= max(np.linalg.norm(f), 1e-9)
        return f, np.cross(f, [0.0, 0.0, 1.0])


# Heights (fraction of body height above the floor), forward and lateral offsets
# (fractions of height; lateral positive = the person's right) of the trunk and head.
_TRUNK = {
    "nose": (0.935, 0.055, 0.0), "head": (0.925, 0.02, 0.0), "neck": (0.845, 0.0, 0.0),
    "spine_shoulder": (0.818, 0.0, 0.0), "spine_mid": (0.70, 0.0, 0.0),
    "spine_base": (0.53, 0.0, 0.0),
    "eye_r": (0.945, 0.05, 0.018), "eye_l": (0.945, 0.05, -0.018),
    "ear_r": (0.935, 0.0, 0.04), "ear_l": (0.935, 0.0, -0.04),
    "shoulder_r": (0.818, 0.0, 0.11), "shoulder_l": (0.818, 0.0, -0.11),
    "hip_r": (0.53, 0.0, 0.055), "hip_l": (0.53, 0.0, -0.055),
    "knee_r": (0.285, 0.01, 0.055), "knee_l": (0.285, 0.01, -0.055),
    "ankle_r": (0.04, 0.0, 0.055), "ankle_l": (0.04, 0.0, -0.055),
    "foot_r": (0.01, 0.13, 0.06), "foot_l": (0.01, 0.13, -0.06),
    "small_toe_r": (0.01, 0.11, 0.09), "small_toe_l": (0.01, 0.11, -0.09),
    "heel_r": (0.01, -0.03, 0.055), "heel_l": (0.01, -0.03, -0.055),
}
_UPPER_ARM, _FOREARM, _HAND_CENTRE, _HAND_TIP = 0.186, 0.146, 0.05, 0.108  # x height
_LEANS_WITH_TRUNK = {"nose", "head", "neck", "spine_shoulder", "spine_mid", "eye_r", "eye_l",
                     "ear_r", "ear_l", "shoulder_r", "shoulder_l"}

_LAYOUT_MAP = {
    "kinect_v2": {
        "SpineBase": "spine_base", "SpineMid": "spine_mid", "Neck": "neck", "Head": "head",
        "ShoulderLeft": "shoulder_l", "ElbowLeft": "elbow_l", "WristLeft": "wrist_l",
        "HandLeft": "hand_l", "ShoulderRight": "shoulder_r", "ElbowRight": "elbow_r",
        "WristRight": "wrist_r", "HandRight": "hand_r", "HipLeft": "hip_l",
        "KneeLeft": "knee_l", "AnkleLeft": "ankle_l", "FootLeft": "foot_l",
        "HipRight": "hip_r", "KneeRight": "knee_r", "AnkleRight": "ankle_r",
        "FootRight": "foot_r", "SpineShoulder": "spine_shoulder",
        "HandTipLeft": "handtip_l", "ThumbLeft": "thumb_l", "HandTipRight": "handtip_r",
        "ThumbRight": "thumb_r"},
    "body_25": {
        "Nose": "nose", "Neck": "spine_shoulder", "RShoulder": "shoulder_r",
        "RElbow": "elbow_r", "RWrist": "wrist_r", "LShoulder": "shoulder_l",
        "LElbow": "elbow_l", "LWrist": "wrist_l", "MidHip": "spine_base", "RHip": "hip_r",
        "RKnee": "knee_r", "RAnkle": "ankle_r", "LHip": "hip_l", "LKnee": "knee_l",
        "LAnkle": "ankle_l", "REye": "eye_r", "LEye": "eye_l", "REar": "ear_r",
        "LEar": "ear_l", "LBigToe": "foot_l", "LSmallToe": "small_toe_l",
        "LHeel": "heel_l", "RBigToe": "foot_r", "RSmallToe": "small_toe_r",
        "RHeel": "heel_r"},
}
_LAYOUT_MAP["coco_18"] = {k: v for k, v in _LAYOUT_MAP["body_25"].items()
                          if k in keypoint_names("coco_18")}
_ARM_KEYPOINTS = ("elbow", "wrist", "hand", "handtip")


def body_points(pose: Pose) -> dict[str, np.ndarray]:
    """Base-frame positions of every body point of ``pose`` (internal names)."""
    pts = _trunk_points(pose, _TRUNK)
    for side in ("right", "left"):
        pts.update(_arm_of(pose, side, shoulder=pts[f"shoulder_{side[0]}"]))
    return pts


def _trunk_points(pose: Pose, names) -> dict[str, np.ndarray]:
    """Base-frame positions of the trunk and head points ``names`` of ``pose``, the trunk
    rotated about the hips by the lean (``body_points`` without the arms)."""
    h = pose.height
    f, r = pose.axes()
    up = np.array([0.0, 0.0, 1.0])
    origin = np.array([pose.xy[0], pose.xy[1], pose.floor_z])

    def placed(name: str) -> np.ndarray:
        zf, ff, rf = _TRUNK[name]
        return origin + up * (zf * h) + f * (ff * h) + r * (rf * h)

    pts = {name: placed(name) for name in names}
    leaning = [name for name in pts if name in _LEANS_WITH_TRUNK]
    if not leaning:
        return pts
    hip = placed("spine_base")
    trunk = placed("spine_shoulder")[2] - hip[2]
    angle = math.asin(min(pose.lean_m / trunk, 0.95))
    c, s = math.cos(angle), math.sin(angle)
    for name in leaning:                    # rotate the trunk about the hips, toward f
        d = pts[name] - hip
        along, vert = d @ f, d[2]
        pts[name] = hip + (d - f * along - up * vert) + f * (along * c + vert * s) \
            + up * (vert * c - along * s)
    return pts


def _shoulder(pose: Pose, side: str) -> np.ndarray:
    """The shoulder of ``side`` as ``body_points`` places it, without the rest of the body."""
    name = f"shoulder_{side[0]}"
    return _trunk_points(pose, (name,))[name]


def _arm_of(pose: Pose, side: str, arm: Arm | None = None,
            shoulder: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The points of ``arm`` (default: the pose's own) on the ``side`` of ``pose``, as
    ``body_points`` places them, without the rest of the body."""
    arm = pose.arm(side) if arm is None else arm
    shoulder = _shoulder(pose, side) if shoulder is None else shoulder
    f, r = pose.axes()
    return _arm_points(shoulder, arm, side[0], pose.height, f,
                       r * (1.0 if side == "right" else -1.0))


def _arm_points(shoulder: np.ndarray, arm: Arm, tag: str, h: float, forward: np.ndarray,
                outward: np.ndarray) -> dict[str, np.ndarray]:
    l1, l2 = _UPPER_ARM * h, _FOREARM * h
    down = np.array([0.0, 0.0, -1.0])
    if arm.wrist is None:
        elbow = shoulder + down * l1 + outward * 0.01
        wrist = elbow + down * l2 + forward * 0.03
    else:
        target = np.asarray(arm.wrist, float)
        d_vec = target - shoulder
        d = float(np.linalg.norm(d_vec))
        u = d_vec / max(d, 1e-9)
        d = min(max(d, abs(l1 - l2) + 1e-3), l1 + l2 - 1e-3)
        wrist = shoulder + u * d
        a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
        b = math.sqrt(max(l1 * l1 - a * a, 0.0))
        hint = down + 0.4 * outward
        v = hint - u * (hint @ u)
        if np.linalg.norm(v) < 1e-6:
            v = outward - u * (outward @ u)
        v /= np.linalg.norm(v)
        elbow = shoulder + u * a + v * b
    hand_dir = (wrist - elbow) / np.linalg.norm(wrist - elbow) if arm.hand_dir is None \
        else np.asarray(arm.hand_dir, float) / np.linalg.norm(arm.hand_dir)
    thumb_side = np.cross(hand_dir, outward)
    return {f"elbow_{tag}": elbow, f"wrist_{tag}": wrist,
            f"hand_{tag}": wrist + hand_dir * (_HAND_CENTRE * h),
            f"handtip_{tag}": wrist + hand_dir * (_HAND_TIP * h),
            f"thumb_{tag}": wrist + hand_dir * (0.04 * h) + thumb_side * (0.03 * h)}


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class _Segment:
    """One piece of the timeline: from ``start`` to ``end`` over [t0, t1].

    ``blend_s`` is how long the posture change takes (None: ``TRANSITION_S`` or the whole
    segment if shorter); ``t1`` is infinite while the person waits for the robot.
    """

    t0: float
    t1: float
    start: Pose
    end: Pose
    walk: bool
    held: str | None
    action: str
    blend_s: float | None = None


@dataclass(frozen=True)
class PersonEvent:
    """Something the person did in reaction to the robot (or gave up waiting for)."""

    t: float
    action: str
    outcome: str


class SimulatedPerson:
    """The scenario's person: ground truth at any time and noisy frames at ``rate_hz``.

    ``tool`` makes the person react to a robot: a callable giving the robot's tool point
    (base frame, m) at scenario time t, or None while it is unknown. With it, ``take``
    waits for the tool and closes the hand on it, and ``hand_back`` holds the hand out
    until the robot has taken the object; the timeline then only resolves as time goes
    on, so ``truth`` and ``frame`` must be asked in time order. Without it the timeline
    is fixed and every call is pure.

    ``gripper`` tells the person what the robot's gripper does, as a hand holding an object
    out feels it: the object is let go when the gripper, open before, closes on it at the
    hand. Without it the person lets go when the tool has rested at the hand long enough to
    close (a guess that a nudge of the resting arm can defeat).
    """

    def __init__(self, scenario: sc.Scenario, *, seed: int | None = None,
                 tool: ToolSource | None = None,
                 gripper: GripperSource | None = None) -> None:
        self.scenario = scenario
        self.layout = scenario.layout
        self.sensor = sensor_model(scenario.sensor, scenario.lighting, scenario.noise)
        self.R_base_cam = camera_rotation(scenario.camera.position, scenario.camera.look_at)
        self._rng = np.random.default_rng(scenario.seed if seed is None else seed)
        self._names = keypoint_names(self.layout)
        self._internal = [_LAYOUT_MAP[self.layout][n] for n in self._names]
        self._arm_idx = np.array([i for i, n in enumerate(self._internal)
                                  if n.rsplit("_", 1)[0] in _ARM_KEYPOINTS])
        self._timeline = _Timeline(scenario, tool, gripper)

    @property
    def duration(self) -> float | None:
        """When the timeline ends (s); None while the person still waits for the robot."""
        return self._timeline.end_time

    @property
    def events(self) -> list[PersonEvent]:
        """The person's reactions so far, in time order."""
        return list(self._timeline.events)

    # ---------------------------------------------------------- ground truth
    def segment_at(self, t: float) -> _Segment:
        self._timeline.advance(t)
        for seg in self._timeline.segments:
            if t < seg.t1:
                return seg
        return self._timeline.segments[-1]

    def action_at(self, t: float) -> str:
        return self.segment_at(t).action

    def holding_at(self, t: float) -> str | None:
        """The object in the person's hand at ``t`` (None: empty-handed)."""
        return self.segment_at(t).held

    def truth(self, t: float) -> tuple[np.ndarray, bool]:
        """(K, 3) true keypoints of the layout at ``t`` and whether the person is in view."""
        seg = self.segment_at(t)
        start, end = seg.start, seg.end
        if seg.walk:
            # The feet move linearly at the walk's speed and the posture blends on top, at
            # the feet's current place. Blending the translation too (start pose to the
            # moving end pose) multiplied the walk by the smoothstep's ramp: a person told
            # to walk at 1.6 m/s peaked at 2.7 m/s.
            s = min(max((t - seg.t0) / (seg.t1 - seg.t0), 0.0), 1.0)
            xy = tuple(np.add(np.multiply(start.xy, 1 - s), np.multiply(end.xy, s)))
            start, end = _moved(start, xy), _moved(end, xy)
        a, b = body_points(start), body_points(end)
        blend_s = seg.blend_s if seg.blend_s is not None else min(TRANSITION_S, seg.t1 - seg.t0)
        blend = _smoothstep((t - seg.t0) / blend_s)
        pts = {k: a[k] + (b[k] - a[k]) * blend for k in a}
        visible = seg.end.visible or t < seg.t1
        return np.array([pts[n] for n in self._internal]), visible

    def hand_position(self, t: float) -> np.ndarray:
        """True wrist position of the person's handover hand at ``t``."""
        kp, _ = self.truth(t)
        return kp[self._names.index(wrist_name(self.layout, self.scenario.person.hand))]

    def expected_std_base(self) -> np.ndarray:
        """Per base axis std the sensor noise gives a still keypoint (rotation of Table 1)."""
        var_cam = np.square(self.sensor.std_cam)
        return np.sqrt(np.square(self.R_base_cam) @ var_cam)

    # ---------------------------------------------------------- the sensor
    def frame(self, t: float, frame_id: int) -> SkeletonFrame:
        """One noisy detection at time ``t`` (seconds of the scenario)."""
        truth, visible = self.truth(t)
        k = len(self._names)
        if not visible:
            return SkeletonFrame(self.layout, np.full((k, 3), np.nan), np.zeros(k),
                                 np.zeros(k, bool), t, frame_id, "sim", "sim")
        rng, m = self._rng, self.sensor
        noise_cam = rng.normal(0.0, 1.0, (k, 3)) * np.asarray(m.std_cam)
        pos = truth + noise_cam @ self.R_base_cam.T
        conf = np.clip(rng.normal(m.confidence[0], m.confidence[1], k), 0.01, 1.0)
        valid = rng.random(k) >= m.dropout_rate
        if m.false_detection_rate and rng.random() < m.false_detection_rate:
            i = int(rng.choice(self._arm_idx))
            jump_cam = np.array([*rng.normal(0.0, 1.0, 2), 0.0])
            jump_cam *= rng.uniform(0.10, 0.40) / max(np.linalg.norm(jump_cam), 1e-9)
            pos[i] = truth[i] + self.R_base_cam @ jump_cam
            conf[i] = rng.uniform(0.05, 0.5)
            valid[i] = True
        conf = np.where(valid, conf, 0.0)
        return SkeletonFrame(self.layout, pos, conf, valid, t, frame_id, "sim", "sim")

    def frames(self, *, start_s: float = 0.0, end_s: float | None = None
               ) -> Iterator[SkeletonFrame]:
        """Frames at the scenario's rate from ``start_s`` to ``end_s`` (default: the end of
        the timeline, however long the person waits for the robot)."""
        dt = 1.0 / self.scenario.rate_hz
        i = int(math.ceil(start_s / dt - 1e-9))
        while True:
            end = self.duration if end_s is None else end_s
            if end is not None and i > int(math.floor(end / dt + 1e-9)):
                return
            yield self.frame(i * dt, i)
            i += 1


# ------------------------------------------------------------------ the timeline
HAND_SPEED_MPS = 0.6       # peak hand speed of a reach-to-grasp (smoothstep: 1.5 D / T)
MIN_MOVE_S = 0.3           # the shortest hand move toward the tool
# A tool offered to the hand rests there until it is taken; at the table it rests only
# while the gripper closes (the planner's grasp_s, 0.6 s). The person reaches for a tool
# that came toward the hand after they asked for it and rests there (moving less than
# 1 cm for 0.8 s): not for the gripper idling at home before the robot set off, nor for
# one that went back home. "Came from" is the last place it rested at least 0.3 s, more
# than 5 cm from where it rests now.
OFFERED_REST_S, STILL_TOLERANCE_M, ORIGIN_REST_S, ORIGIN_MIN_M = 0.8, 0.01, 0.3, 0.05
# Taking an object back, the gripper slows to a stop at the hand: under 5 cm/s counts.
SLOW_MPS, SLOW_WINDOW_S = 0.05, 0.1


def _moved(pose: Pose, xy: tuple[float, float]) -> Pose:
    """``pose`` with the feet at ``xy``; a hand held out moves with the body."""
    dx, dy = xy[0] - pose.xy[0], xy[1] - pose.xy[1]

    def carried(arm: Arm) -> Arm:
        if arm.wrist is None:
            return arm
        return Arm((arm.wrist[0] + dx, arm.wrist[1] + dy, arm.wrist[2]), arm.hand_dir)
    return replace(pose, xy=tuple(xy), right=carried(pose.right), left=carried(pose.left))


def _lean_to_reach(pose: Pose, side: str, point: np.ndarray) -> Pose:
    """Lean further in (up to 0.5 m) until ``point`` is within the arm's reach: a person
    resting a forearm on a table bends forward as far as it takes."""
    reach = 0.97 * (_UPPER_ARM + _FOREARM) * pose.height
    while pose.lean_m < 0.5:
        shoulder = _shoulder(pose, side)
        if np.linalg.norm(point - shoulder) <= reach:
            break
        pose = replace(pose, lean_m=min(pose.lean_m + 0.01, 0.5))
    return pose


def _grasp_point(pts: dict[str, np.ndarray], tag: str, layout: str) -> np.ndarray:
    """Where the perceived hand closes on an object, by the planner's rule
    (``handover.task.planner.hand_end``): the hand tip where the sensor reports one
    (Kinect), else 0.10 m past the wrist along the forearm."""
    if layout == "kinect_v2":
        return pts[f"handtip_{tag}"]
    forearm = pts[f"wrist_{tag}"] - pts[f"elbow_{tag}"]
    return pts[f"wrist_{tag}"] + forearm / np.linalg.norm(forearm) * 0.10


def _hand_on(pose: Pose, side: str, point: np.ndarray, layout: str) -> Pose:
    """``pose`` with the hand closed on ``point``: the wrist placed so that the grasp point
    lands on ``point``, leaning in (a tool too far) or straightening up (a tool offered
    next to the shoulder of a person leaning over it) as far as that takes, at most 0.5 m;
    clamped to the arm's reach when no lean gets there."""
    best, best_error = pose, math.inf
    for lean in sorted(np.arange(0.0, 0.501, 0.05), key=lambda x: abs(x - pose.lean_m)):
        trial, error = _place_grasp(replace(pose, lean_m=float(lean)), side, point, layout)
        if error < best_error - 1e-3:      # the nearest lean that does clearly better
            best, best_error = trial, error
        if best_error < 1e-3:
            break
    return best


def _place_grasp(pose: Pose, side: str, point: np.ndarray, layout: str) -> tuple[Pose, float]:
    """The wrist that puts the grasp point on ``point`` (fixed point: the forearm's
    direction depends on the wrist) and how far from ``point`` it stays (m).

    Only the arm is placed on each iteration: ``_hand_on`` tries up to eleven leans of
    nine iterations each, and placing the whole body every time (about 0.8 ms) made the
    person's reaction to a presented tool take 35-60 ms of CPU inside the frame loop: on
    the loaded 2-core VM the frames around the take then went out 100-300 ms late, the
    daemon's person went stale (a protective stop) and the safety filter pushed the arm
    about while the hand closed on the tool."""
    tag = side[0]
    shoulder = _shoulder(pose, side)
    away = (point - shoulder) / max(float(np.linalg.norm(point - shoulder)), 1e-9)
    forward, right = pose.axes()
    outward = right * (1.0 if side == "right" else -1.0)

    def grasp_error(wrist: np.ndarray) -> np.ndarray:
        arm = _arm_points(shoulder, Arm(tuple(wrist)), tag, pose.height, forward, outward)
        return point - _grasp_point(arm, tag, layout)

    wrist = point - away * 0.10
    error = grasp_error(wrist)
    for _ in range(8):
        if np.linalg.norm(error) < 1e-4:
            break
        wrist = wrist + error
        error = grasp_error(wrist)
    return pose.with_arm(side, Arm(tuple(wrist))), float(np.linalg.norm(error))


def _hand_distance(pose: Pose, side: str, point: np.ndarray) -> float:
    """Distance from ``point`` to the hand (the segment wrist -> hand tip)."""
    pts = _arm_of(pose, side)
    a, b = pts[f"wrist_{side[0]}"], pts[f"handtip_{side[0]}"]
    ab = b - a
    s = min(max(float((point - a) @ ab / (ab @ ab)), 0.0), 1.0)
    return float(np.linalg.norm(point - (a + s * ab)))


@dataclass
class _Wait:
    """The person waiting on the robot during one action, from ``t0`` at ``pose``."""

    action: sc.Take | sc.HandBack
    t0: float
    pose: Pose
    side: str
    asked_t: float = 0.0                 # take: the tool must arrive after this
    near_since: float | None = None
    gripper_opened: bool = False         # hand_back: the gripper was seen open meanwhile


class _Timeline:
    """The scenario's actions as segments, resolved as far as the robot lets it be.

    Actions with a fixed duration resolve at once. A ``take`` or ``hand_back`` with a
    tool source to watch opens a wait (a segment without an end); ``advance(t)`` closes
    it when the robot has done its part (or the wait timed out) and resolves on.
    """

    def __init__(self, scn: sc.Scenario, tool: ToolSource | None,
                 gripper: GripperSource | None = None) -> None:
        self.scn, self.tool, self.gripper = scn, tool, gripper
        p = scn.person
        self.segments: list[_Segment] = []
        self.events: list[PersonEvent] = []
        self._pose = Pose(xy=tuple(p.position), facing=tuple(p.facing), height=p.height_m,
                          floor_z=scn.room.floor_z)
        self._t, self._held, self._next = 0.0, None, 0
        self._wait: _Wait | None = None
        self._tool_track: deque[tuple[float, np.ndarray]] = deque()
        self._rest: tuple[float, np.ndarray] | None = None   # since when, where the tool rests
        self._origins: deque = deque(maxlen=8)   # where it rested a while, newest last
        self._last_t = -math.inf
        self._resolve()

    @property
    def end_time(self) -> float | None:
        return self.segments[-1].t1 if self._wait is None else None

    # -- fixed actions -------------------------------------------------------------
    def _resolve(self) -> None:
        """Resolve actions until the timeline ends or the person waits for the robot."""
        while self._wait is None and self._next < len(self.scn.timeline):
            action = self.scn.timeline[self._next]
            self._next += 1
            if self.tool is not None and self._reacts(action):
                self._open_wait(action)
            else:
                self._fixed(action)

    @staticmethod
    def _reacts(action: sc.Action) -> bool:
        return (isinstance(action, sc.Take) and action.wait_for_tool) or \
            (isinstance(action, sc.HandBack) and action.wait_for_robot)

    def _append(self, duration: float, end: Pose, action: sc.Action, *, walk: bool = False,
                blend_s: float | None = None) -> None:
        self.segments.append(_Segment(self._t, self._t + duration, self._pose, end, walk,
                                      self._held, action.__struct_config__.tag, blend_s))
        self._t += duration
        self._pose = end

    def _fixed(self, action: sc.Action) -> None:
        scn, pose = self.scn, self._pose
        duration = sc.action_duration(action, pose.xy)
        hand = getattr(action, "hand", None) or scn.person.hand
        f, _ = pose.axes()
        walk = False
        match action:
            case sc.Stand():
                pose = replace(pose, lean_m=0.0, right=Arm(), left=Arm())
            case sc.Request():
                shoulder = _shoulder(pose, hand)
                wrist = shoulder + f * 0.25 + np.array([0.0, 0.0, 0.12])
                pose = pose.with_arm(hand, Arm(tuple(wrist), (0.0, 0.0, 1.0)))
            case sc.Reach(target=target):
                pose = pose.with_arm(hand, Arm(tuple(target)))
            case sc.Take():
                self._held = action.object
            case sc.RestArm(point=point, arm=arm):
                wrist = (point[0], point[1], scn.room.table_z + 0.04)
                pose = _lean_to_reach(pose, arm, np.asarray(wrist))
                pose = pose.with_arm(arm, Arm(wrist, (f[0], f[1], 0.0)))
            case sc.LeanIn(distance_m=distance):
                pose = replace(pose, lean_m=distance)
            case sc.Walk(to=to) | sc.Leave(to=to):
                walk = True
                facing = tuple(np.add(to, f[:2])) if isinstance(action, sc.Leave) \
                    else pose.facing
                if isinstance(action, sc.Walk) and not pose.visible:
                    facing = tuple(scn.person.facing)   # coming back: facing the work again
                if isinstance(action, sc.Walk) and math.dist(to, facing) < 0.05:
                    facing = tuple(np.add(to, f[:2]))   # walking onto the point it faced
                if isinstance(action, sc.Walk) and action.arms == "keep":
                    pose = replace(_moved(pose, tuple(to)), facing=facing, visible=True)
                else:
                    pose = replace(pose, xy=tuple(to), facing=facing, lean_m=0.0, right=Arm(),
                                   left=Arm(), visible=not isinstance(action, sc.Leave))
            case sc.HandBack():
                self._append(duration, self._offer_pose(action), action)
                self._held = None
                self._append(TRANSITION_S, self._pose.with_arm(scn.person.hand, Arm()), action)
                return
        self._append(duration, pose, action, walk=walk)

    def _offer_pose(self, action: sc.HandBack) -> Pose:
        pose, side = self._pose, self.scn.person.hand
        target = action.target
        if target is None:  # in front, below the shoulder: far enough to read as offered
            f, _ = pose.axes()
            shoulder = _shoulder(pose, side)
            target = tuple(shoulder + f * 0.40 - np.array([0.0, 0.0, 0.15]))
        return pose.with_arm(side, Arm(tuple(target)))

    # -- waiting for the robot --------------------------------------------------------
    def _open_wait(self, action: sc.Take | sc.HandBack) -> None:
        side = self.scn.person.hand
        if isinstance(action, sc.HandBack):   # the hand goes out, then waits there
            self._append(TRANSITION_S, self._offer_pose(action), action)
        asked = max((seg.t0 for seg in self.segments if seg.action == "request"),
                    default=self._t)
        self.segments.append(_Segment(self._t, math.inf, self._pose, self._pose, False,
                                      self._held, action.__struct_config__.tag))
        self._wait = _Wait(action, self._t, self._pose, side, asked_t=asked)

    def advance(self, t: float) -> None:
        """Look at the robot at ``t`` (in time order) and close a wait that is over."""
        if self._wait is None or t <= self._last_t:
            return
        self._last_t = t
        tool = self.tool(t)
        self._watch(t, tool)
        wait = self._wait
        if t < wait.t0:          # still busy with the actions before: only watching
            return
        timed_out = t - wait.t0 >= wait.action.timeout_s
        if isinstance(wait.action, sc.Take):
            done = self._take(t, tool, timed_out)
        else:
            done = self._handed_back(t, tool, timed_out)
        if done:
            self._wait = None
            self._resolve()

    def _close_wait(self, t: float) -> None:
        last = self.segments[-1]
        self.segments[-1] = replace(last, t1=max(t, last.t0 + 1e-6))
        self._t = self.segments[-1].t1

    def _watch(self, t: float, tool: np.ndarray | None) -> None:
        """Remember the tool's recent path and since when it rests where it is."""
        if tool is None:
            self._tool_track.clear()
            self._rest = None
            self._origins.clear()
            return
        point = np.asarray(tool, float).copy()
        self._tool_track.append((t, point))
        while self._tool_track[0][0] < t - SLOW_WINDOW_S - 0.05:
            self._tool_track.popleft()
        rest = self._rest
        if rest is None or np.linalg.norm(point - rest[1]) > STILL_TOLERANCE_M:
            if rest is None:
                self._origins.append(point)
            elif t - rest[0] >= ORIGIN_REST_S:
                self._origins.append(rest[1])
            self._rest = (t, point)

    def _tool_within(self, t: float, window_s: float, tolerance_m: float) -> bool:
        """The tool was seen throughout the last ``window_s`` and stayed within
        ``tolerance_m`` of where it is now."""
        track = self._tool_track
        if not track or track[0][0] > t - window_s:
            return False
        newest = track[-1][1]
        return all(np.linalg.norm(p - newest) <= tolerance_m
                   for ts, p in track if ts >= t - window_s)

    def _came_from(self, tool: np.ndarray | None) -> np.ndarray | None:
        """Where the tool rested a while before coming here: the newest such place more
        than ``ORIGIN_MIN_M`` away (an arm creeping the last centimetres to its pose
        rests on the way, and that is not where it came from)."""
        if tool is None:
            return None
        for place in reversed(self._origins):
            if np.linalg.norm(place - tool) > ORIGIN_MIN_M:
                return place
        return None

    def _take(self, t: float, tool: np.ndarray | None, timed_out: bool) -> bool:
        wait, action = self._wait, self._wait.action
        rest = self._rest
        origin = self._came_from(tool)
        ready = (tool is not None and rest is not None and origin is not None
                 and rest[0] > wait.asked_t and t - rest[0] >= OFFERED_REST_S
                 and _hand_distance(wait.pose, wait.side, tool) <= action.reach_m
                 and _hand_distance(wait.pose, wait.side, tool)
                 < _hand_distance(wait.pose, wait.side, origin))
        if not ready and not timed_out:
            return False
        self._close_wait(t)
        if not ready:
            self.events.append(PersonEvent(t, "take", f"gave up: no tool stopped within "
                                           f"{action.reach_m} m of the hand in "
                                           f"{action.timeout_s} s"))
            return True
        on_tool = _hand_on(wait.pose, wait.side, np.asarray(tool, float), self.scn.layout)
        wrist = f"wrist_{wait.side[0]}"
        move = float(np.linalg.norm(_arm_of(on_tool, wait.side)[wrist]
                                    - _arm_of(wait.pose, wait.side)[wrist]))
        move_s = max(MIN_MOVE_S, 1.5 * move / HAND_SPEED_MPS)
        self._append(move_s, on_tool, action, blend_s=move_s)
        self._held = action.object
        self.events.append(PersonEvent(self._t, "take", f"holding '{action.object}'"))
        self._append(float(action.duration_s), on_tool, action)
        # ... and brings it in: a hand left out in front would read as handing it back
        self._append(TRANSITION_S, on_tool.with_arm(wait.side, Arm()), action)
        return True

    def _handed_back(self, t: float, tool: np.ndarray | None, timed_out: bool) -> bool:
        wait, action = self._wait, self._wait.action
        near = self._gripping(t, tool) if self.gripper is not None else (
            tool is not None
            and self._tool_within(t, SLOW_WINDOW_S, SLOW_MPS * SLOW_WINDOW_S)
            and _hand_distance(wait.pose, wait.side, tool) <= action.release_radius_m)
        wait.near_since = (wait.near_since if wait.near_since is not None else t) if near \
            else None
        taken = near and t - wait.near_since >= action.release_hold_s
        if not taken and not timed_out:
            return False
        self._close_wait(t)
        if taken:
            self._held = None
            self.events.append(PersonEvent(t, "hand_back", f"'{action.object}' taken back"))
        else:
            self.events.append(PersonEvent(t, "hand_back", f"gave up: the robot did not take "
                                           f"'{action.object}' in {action.timeout_s} s"))
        self._append(TRANSITION_S, self._pose.with_arm(wait.side, Arm()), action)
        return True

    def _gripping(self, t: float, tool: np.ndarray | None) -> bool:
        """The gripper, seen open during this wait, is closing (or closed) on the object at
        the hand: its state no longer open and the tool within ``release_radius_m``."""
        wait = self._wait
        state = self.gripper(t)
        wait.gripper_opened |= state is False
        return (wait.gripper_opened and state is not False and tool is not None
                and _hand_distance(wait.pose, wait.side, tool) <= wait.action.release_radius_m)
