"""``handover perception``: skeleton frames from a source, published at the source's rate.

Sources: ``sim`` (a scenario file's simulated person with the paper's sensor noise),
``replay`` (a TRC or JSON-lines recording, with a camera-to-robot transform and a keypoint
name map) and ``realsense`` (a D435i and a 2D pose model, extra ``realsense``). Frames go
to Zenoh (``handover/<robot>/human``, connecting to ``--connect``) and/or to
``--output FILE.jsonl``; ``--no-publish`` writes the file only.

A sim person that publishes also watches the robot: it subscribes to the robot's state,
computes the tool point with the robot model (``--robot-id``, default the scenario's
robot; ``--tool``), closes the hand on the tool in a ``take`` and holds a ``hand_back`` out
until the robot has taken the object (``--no-react``: the fixed timeline). What the person
did in reaction is printed to stderr, one JSON line per event. Beside each noisy frame it
publishes the person's true pose on ``handover/<robot>/sim/truth`` (for judging a run;
no controller reads it).
"""

from __future__ import annotations

import argparse
import json
import sys

from handover.errors import ValidationError

NAME = "perception"
HELP = "run the perception process: skeleton frames + 10-frame std to Zenoh / JSON lines"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", choices=("sim", "replay", "realsense"), required=True)
    parser.add_argument("--robot", help="robot name in the key expressions "
                        "(default: the scenario's robot id for sim)")
    parser.add_argument("--scenario", help="sim: the scenario TOML file")
    parser.add_argument("--seed", type=int, help="sim: noise seed (default: the scenario's)")
    parser.add_argument("--robot-id", help="sim: robot model whose tool the person reacts to "
                        "(default: the scenario's robot)")
    parser.add_argument("--tool", default="default",
                        help="sim: the robot's tool in the model (as in its profile; default "
                        "'default')")
    parser.add_argument("--no-react", action="store_true",
                        help="sim: play the timeline without watching the robot")
    parser.add_argument("--file", help="replay: the recording (.trc or .jsonl)")
    parser.add_argument("--layout", default="body_25",
                        help="replay/realsense: keypoint layout of the frames (default body_25)")
    parser.add_argument("--transform", help="replay/realsense: camera-to-robot transform "
                        "file (TOML/JSON: rotation or quaternion, translation in m)")
    parser.add_argument("--keypoint-map", help="replay: file marker name -> keypoint name")
    parser.add_argument("--units", choices=("m", "cm", "mm"), default="m",
                        help="replay JSON lines: unit of the coordinates (TRC says its own)")
    parser.add_argument("--rate", type=float, default=30.0,
                        help="realsense: camera frame rate (Hz)")
    parser.add_argument("--serial", help="realsense: device serial number (default: first)")
    parser.add_argument("--pose-model", default="mediapipe",
                        help="realsense: 2D pose model (mediapipe)")
    parser.add_argument("--output", help="also write the frames to this JSON-lines file")
    parser.add_argument("--no-publish", action="store_true", help="do not open Zenoh")
    parser.add_argument("--connect", action="append", default=None,
                        help="Zenoh endpoint to connect to (repeatable; default "
                        "tcp/127.0.0.1:7447)")
    parser.add_argument("--frames", type=int, help="stop after this many frames")
    parser.add_argument("--fast", action="store_true",
                        help="sim/replay: do not pace frames at their rate")


def _frames(args: argparse.Namespace, scenario, tool):
    """(frames iterator, layout, live, the simulated person or None) for the source."""
    if args.source == "sim":
        from handover.task.sim_human import SimulatedPerson
        person = SimulatedPerson(scenario, seed=args.seed, tool=tool,
                                 gripper=tool.gripper if tool is not None else None)
        return person.frames(), person.layout, False, person
    if args.source == "replay":
        from handover.task import replay
        if not args.file:
            raise ValidationError("--source replay needs --file FILE", field="file")
        transform = replay.load_transform(args.transform) if args.transform \
            else replay.CameraTransform()
        names = replay.load_keypoint_map(args.keypoint_map) if args.keypoint_map else None
        records = replay.read_trc(args.file) if args.file.endswith(".trc") \
            else replay.read_jsonl(args.file, units=args.units)
        return (replay.replay_frames(records, args.layout, transform=transform,
                                     keypoint_map=names), args.layout, False, None)
    from handover.task import realsense, replay
    transform = replay.load_transform(args.transform) if args.transform \
        else replay.CameraTransform()
    model = realsense.load_pose_model(args.pose_model, args.layout)
    source = realsense.RealSenseSource(model, transform, fps=int(args.rate),
                                       serial=args.serial)
    return source.frames(), model.layout, True, None


def _scenario(args: argparse.Namespace):
    if args.source != "sim":
        return None
    from handover.task.scenario import load_scenario
    if not args.scenario:
        raise ValidationError("--source sim needs --scenario FILE", field="scenario")
    return load_scenario(args.scenario)


def _reacts(args: argparse.Namespace) -> bool:
    """The sim person watches the robot when it publishes, unless told not to."""
    if args.source != "sim" or args.no_publish or args.no_react:
        return False
    if args.fast:
        raise ValidationError("--fast cannot pace a person who reacts to a robot moving in "
                              "real time; add --no-react", field="fast")
    return True


def run(args: argparse.Namespace) -> int:
    from handover.task.perception import (JsonlSink, RobotToolPoint, TruthSink, ZenohSink,
                                          run_perception)

    scenario = _scenario(args)
    robot = args.robot or (scenario.robot if scenario is not None else None)
    react = _reacts(args)
    if not args.no_publish and not robot:
        raise ValidationError("--robot NAME is needed to publish (or --no-publish)",
                              field="robot")
    if args.no_publish and not args.output:
        raise ValidationError("nothing to do: --no-publish without --output", field="output")
    sinks, session, tool = [], None, None
    try:
        if not args.no_publish:
            from handover.clients.connection import Connection, open_client_session
            session = open_client_session(Connection.from_env(
                connect=tuple(args.connect) if args.connect else None))
            sinks.append(ZenohSink(session, robot))
            if react:
                tool = RobotToolPoint(session, robot, args.robot_id or scenario.robot,
                                      tool=args.tool)
        frames, layout, live, person = _frames(args, scenario, tool)
        if person is not None and session is not None:
            sinks.append(TruthSink(session, robot, person))
        if args.output:
            sinks.append(JsonlSink(args.output))
        stats = run_perception(_reporting(frames, person), sinks, layout=layout,
                               paced=not args.fast, live=live, max_frames=args.frames)
    finally:
        for sink in sinks:
            sink.close()
        if tool is not None:
            tool.close()
        if session is not None:
            session.close()
    extra = {} if tool is None else {"robot_states": tool.states,
                                     "robot_states_refused": tool.refused}
    print(json.dumps({"source": args.source, "layout": layout, **stats.as_dict(), **extra}),
          file=sys.stderr)
    return 0


def _reporting(frames, person):
    """The frames, printing each new event of the simulated person as it happens."""
    told = 0
    for frame in frames:
        if person is not None and len(person.events) > told:
            for event in person.events[told:]:
                print(json.dumps({"person": event.action, "t": round(event.t, 3),
                                  "outcome": event.outcome}), file=sys.stderr, flush=True)
            told = len(person.events)
        yield frame
