"""The perception process: a skeleton source -> 10-frame std -> Zenoh and/or JSON lines.

    handover perception --source sim --scenario tests/scenarios/e1_kinova_dark.toml
    handover perception --source replay --file walk.trc --layout body_25 --transform cam.toml
    handover perception --source realsense --transform cam.toml --robot lab_gen3

Each frame of the source goes through one ``StdTracker`` (the paper's 10-frame std per
keypoint) and then to every sink: ``ZenohSink`` publishes ``proto.HumanFrame`` on
``handover/<robot>/human`` and holds the ``alive/perception`` liveliness token;
``JsonlSink`` writes one JSON object per frame (``--output``), which the replay source
reads back.

Clocks: a live camera stamps frames with ``time.monotonic()`` when they arrive. Simulated
and replayed frames carry their own timeline; the process paces them at their rate (or
as fast as it can with ``--fast``) and puts ``t0 + t`` on the wire, ``t0`` the monotonic
time of the first frame, so the daemon's freshness check works on both. JSON lines keep
the source's own time and clock name.

A keypoint whose std is not known yet (fewer than 3 accepted samples in the window) is
published with confidence 0: the wire contract requires a finite std for any detected
keypoint, and g() could not use it anyway.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Protocol

import numpy as np

from handover.errors import ConfigError
from handover.task.skeleton import SkeletonFrame, StdTracker

__all__ = ["FrameSink", "JsonlSink", "ZenohSink", "TruthSink", "RobotToolPoint", "to_message",
           "from_message", "run_perception", "PerceptionStats"]


class FrameSink(Protocol):
    def write(self, frame: SkeletonFrame, t_capture: float) -> None: ...
    def close(self) -> None: ...


class JsonlSink:
    """One JSON object per frame (``SkeletonFrame.to_json_dict``), flushed per line."""

    def __init__(self, path: str | Path) -> None:
        try:
            self._fh = open(path, "w", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot write the output file: {exc.strerror}",
                              path=str(path)) from None

    def write(self, frame: SkeletonFrame, t_capture: float) -> None:
        self._fh.write(json.dumps(frame.to_json_dict()) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def to_message(frame: SkeletonFrame, *, seq: int, t_capture: float, t_sent: float):
    """The wire ``HumanFrame`` of a tracked frame (see the module docstring on std)."""
    from handover.proto.messages import HumanFrame

    usable = frame.valid & np.all(np.isfinite(frame.std), axis=1)
    conf = np.where(usable, frame.confidence, 0.0)
    nan3 = (math.nan, math.nan, math.nan)
    keypoints = tuple(tuple(map(float, p)) if ok else nan3
                      for p, ok in zip(frame.positions, usable))
    std = tuple(tuple(map(float, s)) if ok else nan3 for s, ok in zip(frame.std, usable))
    return HumanFrame(seq=seq, t_capture=t_capture, t_sent=t_sent, layout=frame.layout,
                      keypoints=keypoints, confidence=tuple(map(float, conf)), std=std,
                      source=frame.source)


def from_message(msg) -> SkeletonFrame:
    """The ``SkeletonFrame`` of a received (decoded and checked) ``HumanFrame``: what a
    subscriber such as the planner hands to g() and f(). Confidence 0 = not detected."""
    conf = np.asarray(msg.confidence, float)
    valid = conf > 0.0
    pos = np.where(valid[:, None], np.asarray(msg.keypoints, float), np.nan)
    std = np.where(valid[:, None], np.asarray(msg.std, float), np.nan)
    return SkeletonFrame(msg.layout, pos, conf, valid, msg.t_capture, msg.seq,
                         msg.source or "zenoh", "monotonic", std)


class ZenohSink:
    """Publishes frames on ``handover/<robot>/human``; ``close()`` undeclares and closes."""

    def __init__(self, session, robot: str) -> None:
        import zenoh

        from handover.proto.codec import HUMAN
        from handover.proto.keys import RobotKeys
        from handover.proto.qos import publisher_qos

        keys = RobotKeys(robot)
        self._session = session
        self._codec = HUMAN
        self._publisher = session.declare_publisher(
            keys.human, encoding=zenoh.Encoding("application/msgpack;schema=HumanFrame"),
            express=True, **publisher_qos("human"))
        self._token = session.liveliness().declare_token(keys.alive("perception"))
        self._seq = 0

    def write(self, frame: SkeletonFrame, t_capture: float) -> None:
        msg = to_message(frame, seq=self._seq, t_capture=t_capture, t_sent=time.monotonic())
        self._publisher.put(self._codec.encode(msg))
        self._seq += 1

    def close(self) -> None:
        for entity in (self._token, self._publisher):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session: nothing left to undo
                pass


class TruthSink:
    """Publishes the simulated person's *true* keypoints beside each noisy frame, on
    ``handover/<robot>/sim/truth`` (a ``HumanFrame``: confidence 1 while in view, std 0,
    source ``sim-truth``, the noisy frame's capture time). A recording then holds what
    the sensor saw and what was really there, so a run's clearance can be judged against
    the person rather than against the controller's (noisier, deliberately grown) view."""

    def __init__(self, session, robot: str, person) -> None:
        import zenoh

        from handover.proto.codec import HUMAN
        from handover.proto.keys import RobotKeys
        from handover.proto.qos import publisher_qos

        self._person = person
        self._codec = HUMAN
        self._publisher = session.declare_publisher(
            RobotKeys(robot).truth, encoding=zenoh.Encoding("application/msgpack;schema=HumanFrame"),
            **publisher_qos("truth"))
        self._seq = 0

    def write(self, frame: SkeletonFrame, t_capture: float) -> None:
        from handover.proto.messages import HumanFrame

        keypoints, visible = self._person.truth(frame.capture_time)
        k = len(keypoints)
        self._publisher.put(self._codec.encode(HumanFrame(
            seq=self._seq, t_capture=t_capture, t_sent=time.monotonic(), layout=frame.layout,
            keypoints=tuple(tuple(map(float, p)) for p in keypoints),
            confidence=(1.0 if visible else 0.0,) * k, std=((0.0, 0.0, 0.0),) * k,
            source="sim-truth")))
        self._seq += 1

    def close(self) -> None:
        try:
            self._publisher.undeclare()
        except Exception:  # already gone with the session: nothing left to undo
            pass


class RobotToolPoint:
    """The robot's tool point, live: what a simulated person reacts to.

    Subscribes to ``handover/<robot>/state`` (``proto.RobotState``) and, when called,
    returns the tool point (the model's ``ee_frame``, base frame, m) of the newest state
    received within ``max_age_s``, else None. The joints are checked against the model's
    limits (with 0.05 rad of slack for the robot's own tracking error); a state that fails
    is counted in ``refused`` and ignored. The forward kinematics runs on call (30 Hz), not
    per state sample. Callable as a ``sim_human.ToolSource`` (the time argument is unused:
    the newest state is the robot now); ``gripper`` is the matching
    ``sim_human.GripperSource``.
    """

    def __init__(self, session, robot: str, robot_id: str, *, tool: str = "default",
                 max_age_s: float = 0.5) -> None:
        from handover.models import load_robot
        from handover.proto.keys import RobotKeys

        self.model = load_robot(robot_id, tool=tool)
        self._data = self.model.make_data()
        self._max_age_s = max_age_s
        self._lock = threading.Lock()
        self._q: np.ndarray | None = None
        self._gripper: bool | None = None
        self._received = -math.inf
        self.states = 0
        self.refused = 0
        self._subscriber = session.declare_subscriber(RobotKeys(robot).state, self._on_state)

    def _on_state(self, sample) -> None:
        from handover.errors import HandoverError
        from handover.proto.codec import STATE

        try:
            state = STATE.decode(sample.payload.to_bytes())
            q = self.model.check_q(state.q, what="state.q", tolerance=0.05)
        except HandoverError:
            with self._lock:
                self.refused += 1
            return
        with self._lock:
            self._q, self._gripper, self._received = q, state.gripper, time.monotonic()
            self.states += 1

    def __call__(self, t: float | None = None) -> np.ndarray | None:
        with self._lock:
            q, received = self._q, self._received
        if q is None or time.monotonic() - received > self._max_age_s:
            return None
        self._data.update(q)
        return self._data.frame_position(self.model.ee_frame).copy()

    def gripper(self, t: float | None = None) -> bool | None:
        """The gripper the newest state within ``max_age_s`` reports: True closed, False
        open, None when unknown, moving, or no state is fresh."""
        with self._lock:
            closed, received = self._gripper, self._received
        return None if time.monotonic() - received > self._max_age_s else closed

    def close(self) -> None:
        try:
            self._subscriber.undeclare()
        except Exception:  # already gone with the session: nothing left to undo
            pass


class PerceptionStats:
    """What a run did: frames delivered, frames later than half a period and by how much."""

    def __init__(self) -> None:
        self.frames = 0
        self.late = 0
        self.max_lateness_s = 0.0

    def as_dict(self) -> dict:
        return {"frames": self.frames, "late": self.late,
                "max_lateness_ms": self.max_lateness_s * 1e3}


def run_perception(frames: Iterable[SkeletonFrame], sinks: list[FrameSink], *,
                   layout: str, paced: bool = True, live: bool = False,
                   max_frames: int | None = None, window: int = 10) -> PerceptionStats:
    """Track and deliver ``frames`` to ``sinks`` until the source ends or ``max_frames``.

    ``paced``: sleep until each frame's own time (sim, replay) instead of running flat out.
    ``live``: the frames already carry ``time.monotonic()`` capture times (a camera).
    """
    tracker = StdTracker(layout, window=window)
    stats = PerceptionStats()
    t0_mono: float | None = None
    t0_src = 0.0
    for frame in _limited(frames, max_frames):
        if live:
            t_capture = frame.capture_time
        else:
            if t0_mono is None:
                t0_mono, t0_src = time.monotonic(), frame.capture_time
            t_capture = t0_mono + (frame.capture_time - t0_src)
            if paced:
                lateness = time.monotonic() - t_capture
                if lateness < 0:
                    time.sleep(-lateness)
                elif lateness > 0.5 / 30:
                    stats.late += 1
                    stats.max_lateness_s = max(stats.max_lateness_s, lateness)
        tracked = tracker.update(frame)
        for sink in sinks:
            sink.write(tracked, t_capture)
        stats.frames += 1
    return stats


def _limited(frames: Iterable[SkeletonFrame], n: int | None) -> Iterator[SkeletonFrame]:
    for i, frame in enumerate(frames):
        if n is not None and i >= n:
            return
        yield frame
