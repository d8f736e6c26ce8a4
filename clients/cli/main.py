"""Entry point of the ``handover`` command.

Exit codes: 0 success, 1 the job ran and failed (a handover that did not complete, a
benchmark that missed its target when asked to enforce it), 2 a user error (bad argument,
bad file, unknown robot): one readable line on stderr and no traceback, 130 interrupted.
Unexpected exceptions keep their traceback: they are bugs and should be reported as such.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from types import ModuleType

import msgspec

from handover import __version__
from handover.clients.cli import commands as _commands_pkg
from handover.errors import HandoverError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _command_modules() -> list[ModuleType]:
    modules = []
    for info in sorted(pkgutil.iter_modules(_commands_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_commands_pkg.__name__}.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            modules.append(module)
    return modules


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handover",
        description="Safe human-robot handover: controller daemon, task level, tools.",
    )
    parser.add_argument("--version", action="version", version=f"safe-handover {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.register(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args._run(args)
    except KeyboardInterrupt:
        print("handover: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (HandoverError, msgspec.ValidationError, FileNotFoundError, IsADirectoryError,
            PermissionError) as exc:
        print(f"handover {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
