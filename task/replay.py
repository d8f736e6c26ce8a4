"""Replay of recorded skeletons: TRC motion-capture files and JSON lines of keypoints.

Both readers yield ``SkeletonFrame``s in the robot base frame. A recording is in the
recording device's frame and names; ``CameraTransform`` maps its points into the base frame
(p_base = R p_cam + t, after scaling the file's units to metres), and a keypoint-name map
renames the file's markers to the chosen layout's keypoints (unmapped markers are
dropped, layout keypoints with no marker are reported missing).

TRC (the mocap text format): line 1 ``PathFileType``, line 2 the header keys, line 3
their values (DataRate, Units, ...), line 4 ``Frame# Time`` and the marker names (each over
three columns), line 5 the X/Y/Z sub-headers, then one tab-separated row per frame;
empty cells are missing markers. The header's frame count is not trusted (public files
disagree with their own rows), the rows are.

JSON lines: one object per line, ``{"t" | "capture_time": s, "keypoints": {name: [x, y, z]
| null}, "confidence": {name: c}?}``; the perception process's own ``--output`` files are
of this form, so a recorded run can be replayed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handover.errors import ConfigError
from handover.task.skeleton import SkeletonFrame, keypoint_names
from handover.tomlfile import located, parse

__all__ = ["CameraTransform", "read_trc", "read_jsonl", "load_transform", "load_keypoint_map",
           "replay_frames", "RecordedFrame"]

_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


@dataclass(frozen=True)
class CameraTransform:
    """p_base = R @ (scale * p_file) + t. ``R`` a rotation (checked), ``t`` in metres."""

    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = np.asarray(self.R, float).reshape(3, 3)
        t = np.asarray(self.t, float).reshape(3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError(f"rotation is not a proper rotation matrix: {R.tolist()}",
                              field="rotation")
        if not np.all(np.isfinite(t)):
            raise ConfigError(f"translation must be finite, got {t.tolist()}",
                              field="translation")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return points @ self.R.T + self.t


@dataclass(frozen=True)
class RecordedFrame:
    """One row of a recording, before renaming and transforming: {marker: xyz in m}."""

    time: float
    points: dict[str, np.ndarray | None]
    confidence: dict[str, float] | None = None


def _table(path: Path) -> tuple[str, dict]:
    """The text and top-level table of a side file, JSON if it ends in ``.json``, else
    TOML; a syntax error starts ``file:line:column:`` like a profile's."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".json":
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not valid JSON: {exc.msg}", path=str(path), line=exc.lineno,
                              column=exc.colno) from None
    else:
        raw = parse(text, path=str(path))
    if not isinstance(raw, dict):
        raise ConfigError("must be a table (a JSON object) at the top level", path=str(path))
    return text, raw


def load_transform(path: str | Path) -> CameraTransform:
    """A camera-to-base transform file (TOML or JSON): ``rotation`` 3x3 rows or
    ``quaternion`` [w, x, y, z], and ``translation`` [x, y, z] in metres."""
    path = Path(path)
    text, raw = _table(path)
    try:
        t = np.asarray(raw.get("translation", [0.0, 0.0, 0.0]), float)
        if "quaternion" in raw:
            w, x, y, z = np.asarray(raw["quaternion"], float) / np.linalg.norm(raw["quaternion"])
            R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                          [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                          [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        else:
            R = np.asarray(raw.get("rotation", np.eye(3)), float)
        return CameraTransform(R, t)
    except ConfigError as exc:  # the transform's checks name the field; the line is TOML's
        raise located(exc, "" if path.suffix == ".json" else text, str(path)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"rotation/quaternion/translation malformed: {exc}",
                          path=str(path)) from None


def load_keypoint_map(path: str | Path) -> dict[str, str]:
    """A {file marker name: layout keypoint name} table (TOML or JSON, one flat table)."""
    path = Path(path)
    _, raw = _table(path)
    raw = raw.get("keypoints", raw)
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in raw.items()):
        raise ConfigError("keypoint map must map marker names to keypoint names (strings)",
                          path=str(path))
    return dict(raw)


def read_trc(path: str | Path) -> Iterator[RecordedFrame]:
    """Rows of a TRC file, markers in metres (the header's ``Units`` converted)."""
    path = Path(path)
    with path.open(encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise ConfigError("not a TRC file (no PathFileType header)", path=str(path), line=1)
    keys = lines[1].split("\t")
    values = lines[2].split("\t")
    header = dict(zip((k.strip() for k in keys), (v.strip() for v in values)))
    units = header.get("Units", "m")
    if units not in _UNITS:
        raise ConfigError(f"unknown Units '{units}' (known: m, cm, mm)", path=str(path),
                          line=3, field="Units")
    scale = _UNITS[units]
    names_row = lines[3].split("\t")
    markers = [n.strip() for n in names_row[2::3] if n.strip()]
    for number, row in enumerate(lines[5:], start=6):
        if not row.strip():
            continue
        cells = row.split("\t")
        try:
            t = float(cells[1])
        except (IndexError, ValueError):
            raise ConfigError(f"row has no valid Time cell: {row[:60]!r}", path=str(path),
                              line=number) from None
        pts: dict[str, np.ndarray | None] = {}
        for m, name in enumerate(markers):
            xyz = cells[2 + 3 * m: 5 + 3 * m]
            try:
                v = np.array([float(c) for c in xyz]) * scale if len(xyz) == 3 and all(
                    c.strip() for c in xyz) else None
            except ValueError:
                raise ConfigError(f"marker {name}: not a number in {xyz}", path=str(path),
                                  line=number) from None
            pts[name] = v if v is not None and np.all(np.isfinite(v)) else None
        yield RecordedFrame(t, pts)


def read_jsonl(path: str | Path, *, units: str = "m") -> Iterator[RecordedFrame]:
    """Frames of a JSON-lines keypoint file (see the module docstring)."""
    path = Path(path)
    scale = _UNITS[units]
    with path.open(encoding="utf-8") as fh:
        for number, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                t = float(rec.get("capture_time", rec.get("t")))
                kps = rec["keypoints"]
                pts = {str(n): None if v is None else np.asarray(v, float).reshape(3) * scale
                       for n, v in kps.items()}
                conf = rec.get("confidence")
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"bad keypoint record: {exc}", path=str(path),
                                  line=number) from None
            if not math.isfinite(t):
                raise ConfigError("time is not finite", path=str(path), line=number)
            yield RecordedFrame(t, pts, None if conf is None else
                                {str(k): float(c) for k, c in conf.items()})


def replay_frames(records: Iterator[RecordedFrame], layout: str, *,
                  transform: CameraTransform | None = None,
                  keypoint_map: Mapping[str, str] | None = None,
                  source: str = "replay") -> Iterator[SkeletonFrame]:
    """Rename, transform and package recorded rows as frames of ``layout``."""
    names = keypoint_names(layout)
    index = {n: i for i, n in enumerate(names)}
    transform = transform or CameraTransform()
    for frame_id, rec in enumerate(records):
        pos = np.full((len(names), 3), np.nan)
        conf = np.zeros(len(names))
        for marker, p in rec.points.items():
            name = keypoint_map.get(marker) if keypoint_map is not None else marker
            i = index.get(name) if name is not None else None
            if i is None or p is None:
                continue
            pos[i] = transform.apply(p)
            conf[i] = 1.0 if rec.confidence is None else min(max(rec.confidence.get(marker, 1.0), 0.0), 1.0)
        yield SkeletonFrame(layout, pos, conf, np.isfinite(pos).all(axis=1), rec.time,
                            frame_id, source, "recording")
