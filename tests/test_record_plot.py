"""The paper's figures: they render, and the capsules drawn are the capsules given."""

from __future__ import annotations

import matplotlib.image
import numpy as np

from handover.record.plot import BandSpan, Profile, _capsule_mesh, plot_capsule_scene, plot_profile


def _distance_to_segment(p, a, b):
    ab = b - a
    s = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def test_capsule_surface_points_lie_at_the_radius():
    a, b, r = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, 0.9]), 0.07
    X, Y, Z = _capsule_mesh(a, b, r)
    pts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(_distance_to_segment(pts, a, b), r, atol=1e-9)
    # both caps are reached: the extreme points along the axis are r beyond the ends
    axis = (b - a) / np.linalg.norm(b - a)
    along = (pts - a) @ axis
    np.testing.assert_allclose([along.min(), along.max()], [-r, np.linalg.norm(b - a) + r], atol=1e-9)


def test_point_capsule_is_a_sphere():
    c = np.array([1.0, 0.0, 1.6])
    X, Y, Z = _capsule_mesh(c, c, 0.12)
    pts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(pts - c, axis=1), 0.12, atol=1e-9)


def test_profile_and_scene_render_to_png(tmp_path):
    t = np.linspace(0.0, 10.0, 200)
    q = np.zeros((200, 6))
    prof = Profile(t=t, min_distance=np.where(t < 2, np.nan, 0.3), margin=0.05, q=q,
                   q_ref=np.full_like(q, np.nan), ee=np.zeros((200, 3)), ee_goal=np.zeros((200, 3)),
                   bands=[BandSpan(0, 2, "idle"), BandSpan(2, 10, "deliver")])
    out = plot_profile(prof, tmp_path / "profile.png")
    assert matplotlib.image.imread(out).shape[2] in (3, 4)
    seg = np.array([[[0, 0, 0], [0, 0, 0.5]]], float)
    out = plot_capsule_scene(tmp_path / "scene.png", human=(seg + 1.0, [0.1]),
                             robot_initial=(seg, [0.1]), robot_adapted=(seg + 0.1, [0.1]))
    assert matplotlib.image.imread(out).shape[0] > 100
