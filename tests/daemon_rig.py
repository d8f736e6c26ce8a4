"""Compatibility names for the daemon test rig: ``daemon_support`` now waits for the
daemon's endpoint by itself (``DaemonProcess.client``)."""

from __future__ import annotations

from daemon_support import DaemonProcess, DaemonRig


def client_when_listening(daemon: DaemonProcess, timeout_s: float = 25.0):
    return daemon.client(wait_s=timeout_s)


ListeningDaemonRig = DaemonRig
