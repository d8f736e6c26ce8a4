"""RealSense source: depth sampling, deprojection, and a software D435i whose framesets go
through librealsense's syncer and align (depth units, intrinsics) to base-frame keypoints."""

import numpy as np
import pytest

from handover.task.realsense import (PinholeIntrinsics, RealSenseSource, deproject_pinhole,
                                     depth_at_keypoints, import_realsense)
from handover.task.replay import CameraTransform
from handover.task.skeleton import keypoint_names

W, H = 64, 48
INTR = PinholeIntrinsics(W, H, fx=50.0, fy=52.0, ppx=31.5, ppy=23.5)


def _depth_image():
    """Depth (m): a plane at 1.2 m tilting with u, and a background step at u >= 50."""
    u = np.arange(W)[None, :].repeat(H, axis=0)
    depth = 1.2 + 0.002 * u
    depth[:, 50:] = 3.0
    depth[0:6, 0:6] = 0.0            # no data in one corner
    return depth


class FixedPose:
    """A 2D 'pose model' for the test: the same pixel keypoints in every image."""

    layout = "body_25"

    def __init__(self):
        k = len(keypoint_names(self.layout))
        self.uv = np.full((k, 2), np.nan)
        self.conf = np.zeros(k)
        self.uv[1], self.conf[1] = (20.0, 10.0), 0.9     # Neck: on the plane
        self.uv[4], self.conf[4] = (40.0, 30.0), 0.8     # RWrist: on the plane
        self.uv[7], self.conf[7] = (50.0, 30.0), 0.7     # LWrist: on the depth edge
        self.uv[0], self.conf[0] = (1.0, 1.0), 0.9       # Nose: no depth there

    def detect(self, rgb):
        assert rgb.shape == (H, W, 3)
        return self.uv.copy(), self.conf.copy()


def test_depth_window_median_rejects_edges_and_holes():
    uv = np.array([[40.0, 30.0], [50.0, 30.0], [1.0, 1.0], [6.0, 6.0], [np.nan, 3.0],
                   [100.0, 3.0]])
    depth = _depth_image()
    z = depth_at_keypoints(depth, uv)
    assert z[0] == pytest.approx(1.2 + 0.002 * 40)
    assert np.isnan(z[1])            # window spans the 1.3 m -> 3 m step
    assert np.isnan(z[2])            # no depth in the window
    window = depth[4:9, 4:9]
    assert z[3] == pytest.approx(np.median(window[window > 0]))   # zeros are left out
    assert np.isnan(z[4]) and np.isnan(z[5])


def test_pinhole_deprojection_matches_librealsense():
    rs = import_realsense()
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 50.0, 52.0, 31.5, 23.5
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [W, H], (20, 2))
    z = rng.uniform(0.3, 3.0, 20)
    ours = deproject_pinhole(INTR, uv, z)
    theirs = np.array([rs.rs2_deproject_pixel_to_point(intr, list(p), float(d))
                       for p, d in zip(uv, z)])
    np.testing.assert_allclose(ours, theirs, atol=1e-6)


class SoftwareD435i:
    """A software-only D435i: z16 depth + rgb8 colour, same intrinsics, identity extrinsics;
    ``framesets(n)`` injects n frame pairs and yields what librealsense's syncer makes of
    them."""

    def __init__(self):
        rs = self.rs = import_realsense()
        self.dev = rs.software_device()
        self.sensors = (self.dev.add_sensor("Depth"), self.dev.add_sensor("Color"))
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 50.0, 52.0, 31.5, 23.5
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
        self.profiles = []
        for sensor, stream, fmt, bpp, uid in ((self.sensors[0], rs.stream.depth, rs.format.z16, 2, 0),
                                              (self.sensors[1], rs.stream.color, rs.format.rgb8, 3, 1)):
            vs = rs.video_stream()
            vs.type, vs.index, vs.uid, vs.width, vs.height = stream, 0, uid, W, H
            vs.fps, vs.bpp, vs.fmt, vs.intrinsics = 30, bpp, fmt, intr
            self.profiles.append(sensor.add_video_stream(vs))
        self.sensors[0].add_read_only_option(rs.option.depth_units, 0.001)
        identity = rs.extrinsics()
        identity.rotation, identity.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.profiles[0].register_extrinsics_to(self.profiles[1], identity)

    def framesets(self, n):
        rs = self.rs
        syncer = rs.syncer()
        for sensor, profile in zip(self.sensors, self.profiles):
            sensor.open(profile)
            sensor.start(syncer)
        depth = np.round(_depth_image() * 1000).astype(np.uint16)
        color = np.zeros((H, W, 3), np.uint8)
        try:
            for i in range(n):
                for sensor, profile, pixels, bpp in ((self.sensors[0], self.profiles[0], depth, 2),
                                                     (self.sensors[1], self.profiles[1], color, 3)):
                    f = rs.software_video_frame()
                    f.pixels, f.bpp, f.stride = pixels, bpp, W * bpp
                    f.timestamp, f.frame_number = i * 1000 / 30, i
                    f.domain = rs.timestamp_domain.hardware_clock
                    f.profile = profile.as_video_stream_profile()
                    if bpp == 2:
                        f.depth_units = 0.001
                    sensor.on_video_frame(f)
                yield syncer.wait_for_frames(1000)
        finally:
            for sensor in self.sensors:
                sensor.stop()
                sensor.close()


def _check(frames, model, transform):
    for f in frames:
        assert f.layout == "body_25" and f.source == "realsense" and f.clock == "monotonic"
        for i in (1, 4):
            u, v = model.uv[i]
            z = 1.2 + 0.002 * round(u)           # the window's median on the tilted plane
            cam = deproject_pinhole(INTR, np.array([[u, v]]), np.array([z]))[0]
            np.testing.assert_allclose(f.positions[i], transform.apply(cam), atol=2e-3)
            assert f.confidence[i] == pytest.approx(model.conf[i])
        assert not f.valid[7] and f.confidence[7] == 0.0     # depth edge rejected
        assert not f.valid[0]                                # no depth
        assert not f.valid[2]                                # not detected at all


TRANSFORM = CameraTransform(R=[[0, 0, 1], [-1, 0, 0], [0, -1, 0]], t=[1.5, 0.0, 0.4])


def test_camera_framesets_through_align_to_base_frame_keypoints():
    rs = import_realsense()
    model = FixedPose()
    frames = list(RealSenseSource(model, TRANSFORM).frames_from(rs, SoftwareD435i().framesets(5)))
    # the syncer hands the very first depth frame over alone (no colour yet): skipped
    assert [f.frame_id for f in frames] == list(range(len(frames))) and len(frames) >= 4
    _check(frames, model, TRANSFORM)
