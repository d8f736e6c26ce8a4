"""The paper's figures from a run: the handover profile and the capsule scene.

- ``plot_profile``: minimum robot-human distance against the safety margin, end-effector
  position against its goals, joints against their references, with the idle / grab /
  deliver / return phases shaded (the paper's Figs. 8 and 9).
- ``plot_capsule_scene``: the person's capsules (blue), the robot's initial IK
  configuration (red) and the adapted one (green) (the paper's Fig. 5).

Both take plain arrays so that a recording, a simulation or a test can feed them; the
extraction from a recording is in ``handover.record.profile``. matplotlib (the ``plot``
extra) renders off-screen to PNG.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Profile", "BandSpan", "plot_profile", "plot_capsule_scene", "BAND_COLOURS"]

# The paper's colours: green idle, blue grab, red deliver, purple return.
BAND_COLOURS = {"idle": "#2ca02c", "grab": "#1f77b4", "deliver": "#d62728", "return": "#9467bd"}


@dataclass(frozen=True)
class BandSpan:
    start: float
    end: float
    band: str


@dataclass
class Profile:
    """Time series of one run; ``t`` in seconds from the start, distances in metres."""

    t: np.ndarray
    min_distance: np.ndarray                   # NaN where no person was seen
    margin: float
    q: np.ndarray                              # (T, nq)
    q_ref: np.ndarray                          # (T, nq): the goal being tracked, NaN before any
    ee: np.ndarray                             # (T, 3)
    ee_goal: np.ndarray                        # (T, 3), NaN where none
    bands: list[BandSpan] = field(default_factory=list)
    joint_names: Sequence[str] = ()
    title: str = ""
    true_distance: np.ndarray | None = None    # (T,) to the simulated person's true pose,
                                               # contact pairs left out; None: not known


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, bands: list[BandSpan]) -> None:
    for span in bands:
        ax.axvspan(span.start, span.end, color=BAND_COLOURS.get(span.band, "#cccccc"),
                   alpha=0.12, lw=0)


def plot_profile(profile: Profile, path: str | Path) -> Path:
    """Render the handover profile to ``path`` (PNG) and return the path."""
    plt = _matplotlib()
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True,
                             gridspec_kw={"height_ratios": [1.0, 1.2, 1.6]})
    ax_d, ax_ee, ax_q = axes
    for ax in axes:
        _shade(ax, profile.bands)
    ax_d.plot(profile.t, profile.min_distance, color="k", lw=1.2, label="min distance")
    if profile.true_distance is not None:
        ax_d.plot(profile.t, profile.true_distance, color="tab:green", lw=1.0,
                  label="to the true person (contact pairs left out)")
    ax_d.axhline(profile.margin, color="r", ls="--", lw=1.0, label=f"margin {profile.margin:.2f} m")
    ax_d.set_ylabel("distance (m)")
    ax_d.legend(loc="upper right", fontsize=8)
    for i, axis in enumerate("xyz"):
        line, = ax_ee.plot(profile.t, profile.ee[:, i], lw=1.2, label=f"ee {axis}")
        ax_ee.plot(profile.t, profile.ee_goal[:, i], ls="--", lw=1.0, color=line.get_color(),
                   label=f"goal {axis}")
    ax_ee.set_ylabel("end effector (m)")
    ax_ee.legend(loc="upper right", fontsize=7, ncol=3)
    names = list(profile.joint_names) or [f"q{i + 1}" for i in range(profile.q.shape[1])]
    for i, name in enumerate(names):
        line, = ax_q.plot(profile.t, profile.q[:, i], lw=1.1, label=name)
        ax_q.plot(profile.t, profile.q_ref[:, i], ls="--", lw=0.9, color=line.get_color())
    ax_q.set_ylabel("joints (rad); dashed: reference")
    ax_q.set_xlabel("time (s)")
    ax_q.legend(loc="upper right", fontsize=7, ncol=4)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.3) for c in BAND_COLOURS.values()]
    fig.legend(handles, list(BAND_COLOURS), loc="upper center", ncol=4, fontsize=8,
               bbox_to_anchor=(0.5, 0.995))
    if profile.title:
        fig.suptitle(profile.title, y=0.965, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _capsule_mesh(p0: np.ndarray, p1: np.ndarray, radius: float, n: int = 14):
    """Surface of a capsule: a cylinder between the end points closed by two hemispheres."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, helper)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    phi = np.linspace(0.0, 2.0 * np.pi, n)
    # polar angle from -pi/2 (bottom cap) through the cylinder to +pi/2 (top cap)
    theta = np.concatenate([np.linspace(-np.pi / 2, 0.0, n // 2), np.linspace(0.0, np.pi / 2, n // 2)])
    offset = np.concatenate([np.zeros(n // 2), np.full(n // 2, length)])
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    cp, sp = np.cos(phi)[None, :], np.sin(phi)[None, :]
    pts = (p0[None, None, :]
           + radius * ct[..., None] * (cp[..., None] * x + sp[..., None] * y)
           + (radius * st + offset[:, None])[..., None] * z)
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _draw_capsules(ax, segments: np.ndarray, radii: np.ndarray, colour: str, alpha: float) -> None:
    for (p0, p1), r in zip(np.asarray(segments, float), np.asarray(radii, float)):
        X, Y, Z = _capsule_mesh(p0, p1, float(r))
        ax.plot_surface(X, Y, Z, color=colour, alpha=alpha, linewidth=0, shade=True)


def plot_capsule_scene(path: str | Path, *, human: tuple[np.ndarray, np.ndarray],
                       robot_initial: tuple[np.ndarray, np.ndarray] | None = None,
                       robot_adapted: tuple[np.ndarray, np.ndarray] | None = None,
                       goal: np.ndarray | None = None, title: str = "") -> Path:
    """Render the capsule scene: human (blue), initial robot (red), adapted robot (green).

    Each capsule set is ``(segments (K, 2, 3), radii (K,))`` in the robot base frame.
    """
    plt = _matplotlib()
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    sets = [(human, "#1f77b4", 0.35, "human")]
    if robot_initial is not None:
        sets.append((robot_initial, "#d62728", 0.35, "initial IK configuration"))
    if robot_adapted is not None:
        sets.append((robot_adapted, "#2ca02c", 0.45, "adapted configuration"))
    points = []
    for (segments, radii), colour, alpha, _ in sets:
        _draw_capsules(ax, segments, radii, colour, alpha)
        points.append(np.asarray(segments, float).reshape(-1, 3))
    if goal is not None:
        ax.scatter(*np.asarray(goal, float), color="k", s=40, marker="x")
    allpts = np.concatenate(points)
    centre = 0.5 * (allpts.min(axis=0) + allpts.max(axis=0))
    half = 0.5 * float(np.max(allpts.max(axis=0) - allpts.min(axis=0))) + 0.15
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(0.0, centre[2] - half), centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.5) for _, c, _, _ in sets]
    ax.legend(handles, [label for *_, label in sets], loc="upper left", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
