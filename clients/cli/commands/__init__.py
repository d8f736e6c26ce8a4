"""Sub-commands of ``handover``.

Each module here is one sub-command. It defines:

- ``NAME``: the sub-command as typed (``"sim-robot"``),
- ``HELP``: one line for ``handover --help``,
- ``register(parser)``: adds its arguments (and sub-parsers) to its own ``ArgumentParser``,
- ``run(args) -> int``: does the work and returns the exit code.

``handover.clients.cli.main`` discovers the modules, so adding a command is adding a file.
"""
