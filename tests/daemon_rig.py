"""``ListeningDaemonRig``: ``daemon_support.DaemonRig`` with its client opened only once
the daemon's Zenoh endpoint accepts connections.

Clients run in Zenoh client mode, which fails at once while nobody listens; the shared
``DaemonRig`` opens its client right after starting the daemon. Once ``daemon_support``
waits by itself this module can go.
"""

from __future__ import annotations

import time
from pathlib import Path

from daemon_support import DaemonProcess, DaemonRig, HumanPublisher, stand_in_profile
from handover.errors import CommunicationError


def client_when_listening(daemon: DaemonProcess, timeout_s: float = 25.0):
    """``daemon.client()`` as soon as it connects; the error if the daemon died or the
    endpoint stayed closed for ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return daemon.client()
        except CommunicationError:
            if daemon.proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class ListeningDaemonRig(DaemonRig):
    def __init__(self, tmp_path: Path, robot_id: str, robot: str, host: str, port: int,
                 extra: dict[str, str] | None = None) -> None:
        profile, endpoint = stand_in_profile(tmp_path, robot_id, host, port, extra)
        self.daemon = DaemonProcess(profile, endpoint, robot, tmp_path / "daemon.log")
        self.client = client_when_listening(self.daemon)
        self.daemon.wait_ready(self.client)
        self.human = HumanPublisher(endpoint, robot)
