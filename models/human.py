"""The human as capsules, built from skeleton keypoints of any supported layout.

Twelve parts: head, torso, upper arms, forearms, hands, thighs, shins (robots.md 3.3).
Every layout is first mapped by keypoint *name* onto a small canonical skeleton (neck,
head, pelvis, shoulders, elbows, wrists, hand ends, hips, knees, ankles); points a layout
lacks are derived (COCO's neck = mid-shoulders, pelvis = mid-hips; a hand end without a
hand-tip keypoint = 0.10 m past the wrist along the forearm).

A keypoint is *missing* when absent from the input, ``None``, not finite, exactly
(0, 0, 0) (the "not detected" value of OpenPose/COCO tools; no real joint sits at the
robot base origin), or below ``min_confidence`` when a 4th value (confidence) is given.
What happens then is explicit (``missing=``):

- ``"drop"``: each part with a missing end is absent (``HumanCapsules.absent`` names it);
- ``"inflate"``: along a limb (shoulder-elbow-wrist-hand, hip-knee-ankle), the parts
  whose ends are unknown are replaced by one sphere at the nearest known joint, with a
  radius of the parts' largest radius plus their length measured on the *other* side
  (so it contains them in any pose); if the other side is unknown too, or the part is
  not on a limb (head, torso), the part is absent.

Never is a capsule placed at the origin or at a made-up point.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handover.errors import ValidationError

__all__ = ["HumanCapsules", "human_from_keypoints", "load_human_file", "LAYOUTS", "PART_NAMES",
           "default_radii"]

_DATA = Path(__file__).with_name("data") / "human.json"

# ----------------------------------------------------------------------------- layouts
LAYOUTS: dict[str, tuple[str, ...]] = {
    "kinect_v2": (
        "SpineBase", "SpineMid", "Neck", "Head", "ShoulderLeft", "ElbowLeft", "WristLeft",
        "HandLeft", "ShoulderRight", "ElbowRight", "WristRight", "HandRight", "HipLeft",
        "KneeLeft", "AnkleLeft", "FootLeft", "HipRight", "KneeRight", "AnkleRight", "FootRight",
        "SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight"),
    "body_25": (
        "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
        "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar",
        "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
    "coco_18": (
        "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
        "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar"),
    "coco_17": (
        "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
        "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle"),
    "mediapipe_33": (
        "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
        "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
        "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
        "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
        "right_heel", "left_foot_index", "right_foot_index"),
}

# Canonical point -> candidate sources, first available wins. A source is a keypoint
# name, ("mid", a, b) for a midpoint, or ("beyond", elbow, wrist) for the extrapolated
# hand end. Left/right always mean the person's own side (all these layouts agree).
_SOURCES: dict[str, dict[str, list]] = {
    "kinect_v2": {
        "neck": ["Neck", "SpineShoulder"], "head": ["Head"], "pelvis": ["SpineBase"],
        **{f"{j}_{s}": [f"{k}{S}"] for s, S in (("l", "Left"), ("r", "Right"))
           for j, k in (("shoulder", "Shoulder"), ("elbow", "Elbow"), ("wrist", "Wrist"),
                        ("hip", "Hip"), ("knee", "Knee"), ("ankle", "Ankle"))},
        "hand_l": ["HandTipLeft", "HandLeft", ("beyond", "ElbowLeft", "WristLeft")],
        "hand_r": ["HandTipRight", "HandRight", ("beyond", "ElbowRight", "WristRight")],
    },
}
for _layout, _mid in (("body_25", ["MidHip", ("mid", "RHip", "LHip")]),
                      ("coco_18", [("mid", "RHip", "LHip")])):
    _SOURCES[_layout] = {
        "neck": ["Neck", ("mid", "RShoulder", "LShoulder")], "head": ["Nose"], "pelvis": _mid,
        **{f"{j}_{s}": [f"{S}{k}"] for s, S in (("l", "L"), ("r", "R"))
           for j, k in (("shoulder", "Shoulder"), ("elbow", "Elbow"), ("wrist", "Wrist"),
                        ("hip", "Hip"), ("knee", "Knee"), ("ankle", "Ankle"))},
        "hand_l": [("beyond", "LElbow", "LWrist")], "hand_r": [("beyond", "RElbow", "RWrist")],
    }
for _layout in ("coco_17", "mediapipe_33"):
    _SOURCES[_layout] = {
        "neck": [("mid", "left_shoulder", "right_shoulder")], "head": ["nose"],
        "pelvis": [("mid", "left_hip", "right_hip")],
        **{f"{j}_{s}": [f"{S}_{j}"] for s, S in (("l", "left"), ("r", "right"))
           for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")},
        "hand_l": [("beyond", "left_elbow", "left_wrist")],
        "hand_r": [("beyond", "right_elbow", "right_wrist")],
    }

# part -> (proximal canonical point, distal canonical point)
_PARTS: dict[str, tuple[str, str]] = {
    "head": ("neck", "head"),
    "torso": ("neck", "pelvis"),
    "upper_arm_left": ("shoulder_l", "elbow_l"), "upper_arm_right": ("shoulder_r", "elbow_r"),
    "forearm_left": ("elbow_l", "wrist_l"), "forearm_right": ("elbow_r", "wrist_r"),
    "hand_left": ("wrist_l", "hand_l"), "hand_right": ("wrist_r", "hand_r"),
    "thigh_left": ("hip_l", "knee_l"), "thigh_right": ("hip_r", "knee_r"),
    "shin_left": ("knee_l", "ankle_l"), "shin_right": ("knee_r", "ankle_r"),
}
PART_NAMES: tuple[str, ...] = tuple(_PARTS)
# Limbs (parts in order from the root) and their mirror images, for "inflate".
_LIMBS = (("upper_arm_left", "forearm_left", "hand_left"),
          ("upper_arm_right", "forearm_right", "hand_right"),
          ("thigh_left", "shin_left"), ("thigh_right", "shin_right"))
_MIRROR = {p: p.replace("left", "right") if "left" in p else p.replace("right", "left")
           for limb in _LIMBS for p in limb}


def _load_defaults() -> tuple[dict[str, float], float]:
    with open(_DATA, encoding="utf-8") as f:
        data = json.load(f)
    return {k: float(v["radius"]) for k, v in data["parts"].items()}, float(data["hand_extrapolation_m"])


_DEFAULT_RADII, _HAND_EXTRAPOLATION = _load_defaults()


def default_radii() -> dict[str, float]:
    """The default radius of each part (m), from ``models/data/human.json``."""
    return dict(_DEFAULT_RADII)


# ----------------------------------------------------------------------------- value
@dataclass(frozen=True, eq=False)
class HumanCapsules:
    """Human capsules in the robot base frame (m): ``segments`` (M, 2, 3), ``radii`` (M,).

    ``absent`` names the parts that could not be built from the keypoints given.
    """

    names: tuple[str, ...]
    segments: np.ndarray
    radii: np.ndarray
    absent: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        seg = np.array(self.segments, dtype=float).reshape(-1, 2, 3)
        rad = np.array(self.radii, dtype=float).reshape(-1)
        if seg.shape[0] != len(self.names) or rad.shape[0] != len(self.names):
            raise ValidationError(f"human capsules: {len(self.names)} names, {seg.shape[0]} segments, "
                                  f"{rad.shape[0]} radii", field="segments")
        if not (np.isfinite(seg).all() and np.isfinite(rad).all() and (rad >= 0).all()):
            raise ValidationError("human capsules must have finite segments and radii >= 0",
                                  field="segments")
        seg.flags.writeable = False
        rad.flags.writeable = False
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "radii", rad)
        object.__setattr__(self, "names", tuple(self.names))

    def __len__(self) -> int:
        return len(self.names)

    def translated(self, dp) -> HumanCapsules:
        """The same capsules moved by ``dp`` (3,) metres."""
        return HumanCapsules(self.names, self.segments + np.asarray(dp, float).reshape(1, 1, 3),
                             self.radii, self.absent)

    def with_radius_margin(self, margin: float) -> HumanCapsules:
        """Every radius grown by ``margin`` m (a sensing-error allowance)."""
        return HumanCapsules(self.names, self.segments, self.radii + float(margin), self.absent)

    def subset(self, names: Sequence[str]) -> HumanCapsules:
        """Only the named parts (in the order given); others become absent."""
        idx = [self.names.index(n) for n in names]
        rest = tuple(n for n in self.names if n not in names)
        return HumanCapsules(tuple(names), self.segments[idx], self.radii[idx], self.absent + rest)

    def to_json(self) -> dict:
        return {"capsules": [{"name": n, "p0": s[0].tolist(), "p1": s[1].tolist(), "radius": float(r)}
                             for n, s, r in zip(self.names, self.segments, self.radii, strict=True)],
                "absent": list(self.absent)}


# ----------------------------------------------------------------------------- building
def _parse_point(name: str, value, min_confidence: float) -> np.ndarray | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"keypoint '{name}' must be [x, y, z] (or [x, y, z, confidence]) "
                              f"in metres, got {value!r}", field=f"keypoints.{name}", value=value,
                              allowed="[x, y, z] or [x, y, z, c]") from exc
    if arr.shape not in ((3,), (4,)):
        raise ValidationError(f"keypoint '{name}' must be [x, y, z] (or [x, y, z, confidence]), "
                              f"got {arr.size} values", field=f"keypoints.{name}", value=value,
                              allowed="3 or 4 numbers")
    if arr.shape == (4,) and not (np.isfinite(arr[3]) and arr[3] > min_confidence):
        return None
    xyz = arr[:3]
    if not np.isfinite(xyz).all() or not xyz.any():
        return None
    return xyz


def _keypoint_table(layout: str, keypoints, min_confidence: float) -> dict[str, np.ndarray]:
    names = LAYOUTS[layout]
    if isinstance(keypoints, Mapping):
        lookup = {n.lower(): n for n in names}
        items = []
        for key, value in keypoints.items():
            canonical = lookup.get(str(key).lower())
            if canonical is None:
                raise ValidationError(f"unknown {layout} keypoint '{key}'; {layout} names: "
                                      f"{', '.join(names)}", field=f"keypoints.{key}", value=key,
                                      allowed=", ".join(names))
            items.append((canonical, value))
    else:
        rows = list(keypoints)
        if len(rows) != len(names):
            raise ValidationError(f"{layout} has {len(names)} keypoints, got {len(rows)} rows",
                                  field="keypoints", value=len(rows), allowed=str(len(names)))
        items = list(zip(names, rows, strict=True))
    table = {}
    for name, value in items:
        point = _parse_point(name, value, min_confidence)
        if point is not None:
            table[name] = point
    return table


def _resolve(source, table: dict[str, np.ndarray]) -> np.ndarray | None:
    if isinstance(source, str):
        return table.get(source)
    kind, a, b = source
    pa, pb = table.get(a), table.get(b)
    if pa is None or pb is None:
        return None
    if kind == "mid":
        return 0.5 * (pa + pb)
    forearm = pb - pa                     # "beyond": past the wrist b along elbow a -> wrist b
    length = float(np.linalg.norm(forearm))
    if length < 1e-6:
        return None
    return pb + _HAND_EXTRAPOLATION * forearm / length


def _canonical_points(layout: str, table: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    points = {}
    for point, sources in _SOURCES[layout].items():
        for source in sources:
            value = _resolve(source, table)
            if value is not None:
                points[point] = value
                break
    return points


def _merge_radii(radii: Mapping[str, float] | None) -> dict[str, float]:
    merged = dict(_DEFAULT_RADII)
    for part, r in (radii or {}).items():
        if part not in merged:
            raise ValidationError(f"unknown human part '{part}' in radii; parts: {', '.join(PART_NAMES)}",
                                  field=f"radii.{part}", value=part, allowed=", ".join(PART_NAMES))
        try:
            r = float(r)
        except (TypeError, ValueError):
            r = float("nan")
        if not (np.isfinite(r) and r >= 0.0):
            raise ValidationError(f"radius of '{part}' must be finite and >= 0, got {r}",
                                  field=f"radii.{part}", value=r, allowed=">= 0")
        merged[part] = r
    return merged


def _runs(flags: list[bool]) -> list[tuple[int, int]]:
    """(first, last) index of each maximal run of True in ``flags``."""
    runs, start = [], None
    for i, flag in enumerate([*flags, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((start, i - 1))
            start = None
    return runs


def _inflated_limb(limb: tuple[str, ...], points: dict, seg: dict,
                   radii: dict) -> dict[str, tuple[np.ndarray, float]]:
    """Spheres replacing the unknown parts of one limb (see the module docstring)."""
    joints = [_PARTS[limb[0]][0], *(_PARTS[p][1] for p in limb)]
    out = {}
    for first, last in _runs([p not in seg for p in limb]):
        run = limb[first:last + 1]
        mirrors = [seg.get(_MIRROR[p]) for p in run]
        if any(m is None for m in mirrors):
            continue                                     # the other side is unknown too
        anchor = points.get(joints[first])
        if anchor is None:
            anchor = points.get(joints[last + 1])
        if anchor is None:
            continue
        reach = sum(float(np.linalg.norm(m[1] - m[0])) for m in mirrors)
        out["+".join(run)] = (np.stack([anchor, anchor]), max(radii[p] for p in run) + reach)
    return out


def human_from_keypoints(layout: str, keypoints, radii: Mapping[str, float] | None = None,
                         missing: str = "drop", min_confidence: float = 0.0) -> HumanCapsules:
    """Capsules of one person from ``keypoints`` of ``layout`` (robot base frame, m).

    ``keypoints``: a mapping name -> [x, y, z] (names as the layout spells them, any
    case) or a sequence in the layout's order. ``radii``: per-part overrides of the
    defaults. ``missing``: "drop" or "inflate" (module docstring).
    """
    if layout not in LAYOUTS:
        raise ValidationError(f"unknown keypoint layout '{layout}'; known: {', '.join(LAYOUTS)}",
                              field="layout", value=layout, allowed=", ".join(LAYOUTS))
    if missing not in ("drop", "inflate"):
        raise ValidationError(f"missing must be 'drop' or 'inflate', got {missing!r}",
                              field="missing", value=missing, allowed="drop, inflate")
    radius = _merge_radii(radii)
    points = _canonical_points(layout, _keypoint_table(layout, keypoints, min_confidence))
    seg = {part: np.stack([points[a], points[b]]) for part, (a, b) in _PARTS.items()
           if a in points and b in points}
    extra: dict[str, tuple[np.ndarray, float]] = {}
    if missing == "inflate":
        for limb in _LIMBS:
            extra.update(_inflated_limb(limb, points, seg, radius))
    names, segments, radii_out = [], [], []
    for part in PART_NAMES:
        if part in seg:
            names.append(part)
            segments.append(seg[part])
            radii_out.append(radius[part])
    for name, (s, r) in extra.items():
        names.append(name)
        segments.append(s)
        radii_out.append(r)
    covered = set(names) | {p for n in extra for p in n.split("+")}
    absent = tuple(p for p in PART_NAMES if p not in covered)
    return HumanCapsules(tuple(names), np.array(segments).reshape(-1, 2, 3), np.array(radii_out), absent)


def load_human_file(path, missing: str = "drop") -> HumanCapsules:
    """A human from ``{"layout": ..., "keypoints": {name: [x, y, z], ...}, "radii": {...}}``.

    Optional keys: "radii" (per-part overrides), "missing" ("drop" / "inflate").
    Malformed files raise ``ValidationError`` naming the file and the problem.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})",
                              field="file", value=str(path)) from exc
    if not isinstance(obj, dict) or "layout" not in obj or not isinstance(obj.get("keypoints"), (dict, list)):
        raise ValidationError(f"{path}: a human file is {{\"layout\": one of {', '.join(LAYOUTS)}, "
                              "\"keypoints\": {name: [x, y, z], ...}}", field="file", value=str(path))
    unknown = set(obj) - {"layout", "keypoints", "radii", "missing", "frame", "comment"}
    if unknown:
        raise ValidationError(f"{path}: unknown keys {sorted(unknown)}", field="file", value=sorted(unknown))
    try:
        return human_from_keypoints(obj["layout"], obj["keypoints"], radii=obj.get("radii"),
                                    missing=obj.get("missing", missing))
    except ValidationError as exc:
        raise ValidationError(f"{path}: {exc}", field=exc.field, value=exc.value,
                              allowed=exc.allowed) from exc
