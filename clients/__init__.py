"""Client side of safe-handover: the Python client library and the ``handover`` CLI."""
