"""Shared fixtures: free loopback ports and hermetic Zenoh sessions (multicast off)."""

from __future__ import annotations

import json
import socket

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Deselect (not skip) the ``full_run`` tests outside ``make reliability``: they are
    the long runs of the full suite, not a condition this machine lacks."""
    from handover.bench.reliability import full_run

    if full_run():
        return
    deselected = [item for item in items if item.get_closest_marker("full_run")]
    if deselected:
        items[:] = [item for item in items if not item.get_closest_marker("full_run")]
        config.hook.pytest_deselected(items=deselected)


def pytest_collection_finish(session: pytest.Session) -> None:
    """Compile the control kernels before the first test that starts a process needing
    them. A cold cache costs 11-30 s of compilation inside the first daemon's rt process,
    longer than the tests' bring-up timeouts; loaded from the cache it is ~0.5 s."""
    if not any(item.get_closest_marker("integration") for item in session.items):
        return
    from handover.control.precompile import compile_kernels

    cache = compile_kernels()
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None and cache.compiled:
        reporter.write_line(f"control kernels: {cache.summary()}")


def free_port() -> int:
    """A TCP/UDP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_peer(listen: list[str] | None = None, connect: list[str] | None = None):
    """A Zenoh peer session on loopback with multicast scouting off and explicit endpoints."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(listen or []))
    config.insert_json5("connect/endpoints", json.dumps(connect or []))
    return zenoh.open(config)


def zenoh_client(connect: list[str]):
    """A Zenoh session in client mode, as every process but the daemon runs."""
    from handover.clients.connection import Connection, open_client_session

    return open_client_session(Connection(connect=tuple(connect)))


@pytest.fixture
def zenoh_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"
