"""``handover sim-robot fanuc|kinova``: run a robot stand-in as its own process.

The stand-ins live with their adapters; each provides ``add_arguments(parser)`` and
``main(args) -> int``. They are imported only when chosen, so a missing optional piece
of one robot never breaks the other.
"""

from __future__ import annotations

import argparse
import importlib

from handover.errors import HandoverError

NAME = "sim-robot"
HELP = "run a robot stand-in: the FANUC Stream Motion emulator or the fake Kinova Gen3"

_STAND_INS = {
    "fanuc": ("handover.adapters.fanuc.emulator",
              "FANUC R-30iB Plus Stream Motion (J519) controller emulator over UDP"),
    "kinova": ("handover.adapters.kortex.fake_server",
               "fake Kinova Gen3 served to the Kortex backend from its own process"),
}


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="robot", metavar="ROBOT")
    sub.required = True
    for robot, (module_name, help_text) in _STAND_INS.items():
        p = sub.add_parser(robot, help=help_text, description=help_text)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            p.set_defaults(_stand_in=None, _missing=module_name)
            continue
        module.add_arguments(p)
        p.set_defaults(_stand_in=module)


def run(args: argparse.Namespace) -> int:
    if args._stand_in is None:
        raise HandoverError(f"this installation has no {args.robot} stand-in ({args._missing})")
    return int(args._stand_in.main(args) or 0)
