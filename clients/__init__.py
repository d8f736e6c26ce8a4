"""Client side of safe-handover: the Python client library and the ``handover`` CLI.

    from handover.clients import HandoverClient, Connection
"""

from handover.clients.client import (
    HandoverClient, HandoverFailed, HandoverHandle, NoServerError, RequestRefused,
    RequestRejected, RequestTimeout, Subscription,
)
from handover.clients.connection import Connection

__all__ = ["HandoverClient", "HandoverHandle", "HandoverFailed", "Connection", "NoServerError",
           "RequestRefused", "RequestRejected", "RequestTimeout", "Subscription"]
