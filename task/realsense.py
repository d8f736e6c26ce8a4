"""RealSense D435i source: a 2D pose model on the colour image, lifted to 3D with depth.

Install with the extra: ``pip install 'safe-handover[realsense]'`` (pyrealsense2; on
Debian the import also needs ``libusb-1.0-0``). pyrealsense2 and the pose model are
imported only when this source is used.

Per frame (perception.md section 2):
1. depth aligned to colour (``rs.align(rs.stream.color)``), depth scale from the device;
2. the pose model gives pixel keypoints (u, v) and confidences on the RGB image;
3. depth at a keypoint = median of the non-zero depths in a 5x5 window; the sample is
   rejected when the window's spread (max - min of the valid depths) exceeds
   ``max_spread_m``: a wrist on the silhouette edge picks up background depth, the main
   source of Z outliers;
4. deprojection with the colour intrinsics (pinhole, vectorised, when the stream has no
   distortion, which is how the D435i reports its colour stream; else librealsense's own
   ``rs2_deproject_pixel_to_point``) -> camera frame (x right, y down, z forward, m);
5. ``CameraTransform`` -> robot base frame.

Camera frames carry ``time.monotonic()`` at arrival as capture time (the device clock is
not shared with the daemon); the sensor's own timestamp is not used for freshness.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from handover.errors import ConfigError
from handover.task.replay import CameraTransform
from handover.task.skeleton import SkeletonFrame, keypoint_names

__all__ = ["PinholeIntrinsics", "PoseModel2D", "MediaPipePose", "load_pose_model",
           "depth_at_keypoints", "deproject_pinhole", "RealSenseSource", "import_realsense"]

_INSTALL_HINT = ("the realsense source needs pyrealsense2: pip install 'safe-handover[realsense]' "
                 "(and on Debian: apt-get install libusb-1.0-0)")


def import_realsense():
    """pyrealsense2, or a ConfigError saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise ConfigError(f"{_INSTALL_HINT} ({exc})") from None
    return rs


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Colour camera intrinsics in pixels (principal point ``ppx, ppy``, focal ``fx, fy``)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float

    @classmethod
    def from_rs(cls, intr) -> PinholeIntrinsics:
        return cls(intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy)


class PoseModel2D(Protocol):
    """A 2D pose estimator: ``detect(rgb (H, W, 3) uint8) -> (uv (K, 2) px, conf (K,))``
    in the order of ``layout``; undetected keypoints have NaN uv and confidence 0."""

    layout: str

    def detect(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class MediaPipePose:
    """MediaPipe Pose (33 landmarks) through its legacy ``solutions`` API.

    Needs a mediapipe build that ships its model files (0.10.21 bundles
    pose_landmark_full; the wheels from 0.10.30 on ship none, perception.md section 1).
    """

    layout = "mediapipe_33"

    def __init__(self, min_detection_confidence: float = 0.5) -> None:
        try:
            import mediapipe as mp
            self._pose = mp.solutions.pose.Pose(
                static_image_mode=False, model_complexity=1,
                min_detection_confidence=min_detection_confidence)
        except (ImportError, AttributeError) as exc:
            raise ConfigError(
                "the mediapipe pose model needs mediapipe with its bundled model "
                f"(pip install 'mediapipe==0.10.21'): {exc}") from None

    def detect(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = rgb.shape[:2]
        k = len(keypoint_names(self.layout))
        result = self._pose.process(rgb)
        if result.pose_landmarks is None:
            return np.full((k, 2), np.nan), np.zeros(k)
        lm = result.pose_landmarks.landmark
        uv = np.array([[p.x * w, p.y * h] for p in lm])
        conf = np.clip([p.visibility for p in lm], 0.0, 1.0)
        return uv, conf

    def close(self) -> None:
        self._pose.close()


def load_pose_model(name: str, layout: str) -> PoseModel2D:
    """The pose model called ``name`` (``mediapipe``); its layout wins over ``layout``."""
    if name == "mediapipe":
        return MediaPipePose()
    raise ConfigError(f"unknown pose model '{name}' (available: mediapipe)",
                      field="pose_model")


def depth_at_keypoints(depth_m: np.ndarray, uv: np.ndarray, *, window: int = 5,
                       max_spread_m: float = 0.05) -> np.ndarray:
    """(K,) depth in m at each pixel keypoint: median of the window's non-zero depths;
    NaN off the image, with no depth, or when the window spans more than ``max_spread_m``."""
    h, w = depth_m.shape
    half = window // 2
    out = np.full(len(uv), np.nan)
    for i, (u, v) in enumerate(uv):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        c, r = int(round(u)), int(round(v))
        if not (0 <= c < w and 0 <= r < h):
            continue
        patch = depth_m[max(r - half, 0): r + half + 1, max(c - half, 0): c + half + 1]
        valid = patch[patch > 0]
        if valid.size and valid.max() - valid.min() <= max_spread_m:
            out[i] = float(np.median(valid))
    return out


def deproject_pinhole(intr: PinholeIntrinsics, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(K, 3) camera-frame points of pixels ``uv`` at depths ``z`` (no distortion)."""
    x = (uv[:, 0] - intr.ppx) / intr.fx
    y = (uv[:, 1] - intr.ppy) / intr.fy
    return np.column_stack([x * z, y * z, z])


class RealSenseSource:
    """Skeleton frames from a D435i; ``frames_from`` takes framesets from elsewhere (a
    software device in the tests, a recording played by the caller)."""

    def __init__(self, model: PoseModel2D, transform: CameraTransform | None = None, *,
                 width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None,
                 max_spread_m: float = 0.05) -> None:
        self.model = model
        self.transform = transform or CameraTransform()
        self.width, self.height, self.fps = width, height, fps
        self.serial = serial
        self.max_spread_m = max_spread_m

    def _framesets(self, rs) -> Iterator:
        """Depth + colour framesets from the camera (``serial``, or the first one)."""
        pipeline, config = rs.pipeline(), rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        try:
            pipeline.start(config)
        except RuntimeError as exc:
            raise ConfigError(f"cannot start the RealSense pipeline: {exc}") from None
        try:
            while True:
                ok, frameset = pipeline.try_wait_for_frames(2000)
                if not ok:
                    raise ConfigError("the RealSense camera sent no frames for 2 s")
                yield frameset
        finally:
            pipeline.stop()

    def frames(self) -> Iterator[SkeletonFrame]:
        rs = import_realsense()
        yield from self.frames_from(rs, self._framesets(rs))

    def frames_from(self, rs, framesets) -> Iterator[SkeletonFrame]:
        """Skeleton frames from any source of librealsense framesets (depth + colour)."""
        align = rs.align(rs.stream.color)
        frame_id = 0
        for frameset in framesets:
            frame = self._skeleton(rs, align.process(frameset), frame_id)
            if frame is not None:
                frame_id += 1
                yield frame

    def _skeleton(self, rs, frameset, frame_id: int) -> SkeletonFrame | None:
        depth, color = frameset.get_depth_frame(), frameset.get_color_frame()
        if not depth or not color:
            return None
        t = time.monotonic()
        depth_m = np.asanyarray(depth.get_data()).astype(float) * depth.get_units()
        rgb = np.asanyarray(color.get_data())
        uv, conf = self.model.detect(rgb)
        z = depth_at_keypoints(depth_m, uv, max_spread_m=self.max_spread_m)
        intr = color.profile.as_video_stream_profile().get_intrinsics()
        if intr.model == rs.distortion.none or not any(intr.coeffs):
            cam = deproject_pinhole(PinholeIntrinsics.from_rs(intr), uv, z)
        else:
            cam = np.array([rs.rs2_deproject_pixel_to_point(intr, [float(u), float(v)], float(d))
                            if np.isfinite(d) else [np.nan] * 3 for (u, v), d in zip(uv, z)])
        valid = np.isfinite(cam).all(axis=1) & (conf > 0)
        base = np.where(valid[:, None], self.transform.apply(np.nan_to_num(cam)), np.nan)
        return SkeletonFrame(self.model.layout, base, np.where(valid, conf, 0.0), valid, t,
                             frame_id, "realsense", "monotonic")
