"""systemd's notify protocol (sd_notify(3)): one datagram to ``$NOTIFY_SOCKET`` per message.

Written by hand because it is a dozen lines (the ``sdnotify`` package is no smaller) and a
daemon started outside systemd must simply do nothing. ``READY=1`` once the robot is up;
``WATCHDOG=1`` at half of ``$WATCHDOG_USEC`` while the rt loop is healthy; ``STOPPING=1``
when SIGTERM arrives; ``STATUS=...`` is a line ``systemctl status`` shows.
"""

from __future__ import annotations

import os
import socket

__all__ = ["Notifier"]


class Notifier:
    """Sends notify messages if started by systemd (``$NOTIFY_SOCKET`` set), else no-ops."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        if address.startswith("@"):  # abstract namespace socket
            address = "\0" + address[1:]
        self.address = address
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec.isdigit() and mine else None
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) if address else None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *lines: str) -> None:
        if self._sock is not None:
            self._sock.sendto("\n".join(lines).encode(), self.address)

    def ready(self, status: str) -> None:
        self.notify("READY=1", f"STATUS={status}")

    def watchdog(self) -> None:
        self.notify("WATCHDOG=1")

    def stopping(self, status: str) -> None:
        self.notify("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
