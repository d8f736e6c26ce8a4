"""``handover plot FILE.mcap``: the handover profile and the capsule scene as PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from handover.errors import ValidationError

NAME = "plot"
HELP = "render the handover profile and capsule scene of a recording to PNG"


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="MCAP file written by `handover record` or `handover demo`")
    parser.add_argument("--out", default=None, help="folder for the PNGs (default: beside the file)")
    parser.add_argument("--robot", default=None, help="robot name, when several were recorded")
    parser.add_argument("--robot-id", default=None,
                        help="kinematic model (default: from the recording's metadata)")
    parser.add_argument("--margin", type=float, default=None,
                        help="safety margin in m (default: from the recording's metadata)")


def _metadata(path: str) -> dict[str, str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "handover":
                return dict(record.metadata)
    return {}


def run(args: argparse.Namespace) -> int:
    from handover.record.profile import render_figures

    if not Path(args.recording).is_file():
        raise ValidationError(f"no such recording: {args.recording}", field="recording")
    meta = _metadata(args.recording)
    robot_id = args.robot_id or meta.get("robot_id")
    if not robot_id:
        raise ValidationError("the recording does not name its robot model; pass --robot-id",
                              field="--robot-id")
    margin = args.margin if args.margin is not None else float(meta.get("margin_m") or 0.05)
    out = args.out or str(Path(args.recording).with_suffix(""))
    for path in render_figures(args.recording, out, robot_id=robot_id, margin=margin,
                               robot=args.robot or meta.get("robot")):
        print(path)
    return 0
