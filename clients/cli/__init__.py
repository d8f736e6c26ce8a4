"""The ``handover`` command line: one program, one sub-command per module in ``commands/``."""
