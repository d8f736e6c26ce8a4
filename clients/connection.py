"""How a client reaches the system: endpoints, credentials, one Zenoh session.

A client connects to the daemon's listening endpoint (``tcp/127.0.0.1:7447`` on one
machine) with multicast scouting off, so it links at once or fails visibly. It runs in
Zenoh's *client* mode: the daemon's session routes for it, so the planner, perception,
recorders and tools all reach one another through the daemon with no listening port of
their own (two peers without listeners would not see each other). On a secured
deployment it logs in with a user and password taken from the arguments, a password file
or the environment (``HANDOVER_ZENOH_USER`` / ``HANDOVER_ZENOH_PASSWORD``); nothing is
stored in a file of the repository. ``HANDOVER_ZENOH_CONFIG`` names a Zenoh JSON5 file
that every client process applies first (a shorter lease on a link that may be cut, TLS).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from handover.errors import CommunicationError, ConfigError

__all__ = ["Connection", "DEFAULT_ENDPOINT", "open_client_session"]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class Connection:
    """Where and as whom to connect. ``config_file`` is a Zenoh JSON5 file applied first."""

    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    password_file: str | None = None
    config_file: str | None = None

    @classmethod
    def from_env(cls, connect: tuple[str, ...] | None = None, **kw) -> Connection:
        """Fill user and password from ``HANDOVER_ZENOH_USER`` / ``HANDOVER_ZENOH_PASSWORD``
        and the Zenoh config file from ``HANDOVER_ZENOH_CONFIG`` (arguments win)."""
        for key, env in (("user", "HANDOVER_ZENOH_USER"), ("password", "HANDOVER_ZENOH_PASSWORD"),
                         ("config_file", "HANDOVER_ZENOH_CONFIG")):
            if key == "password" and kw.get("password_file"):
                continue                   # a password file given as an argument wins
            if kw.get(key) is None:
                kw[key] = os.environ.get(env) or None
        return cls(connect=tuple(connect) if connect else (DEFAULT_ENDPOINT,), **kw)

    def resolved_password(self) -> str | None:
        if self.password is not None:
            return self.password
        if self.password_file:
            try:
                return Path(self.password_file).read_text().strip()
            except OSError as exc:
                raise ConfigError(f"cannot read the password file: {exc.strerror}",
                                  path=self.password_file) from None
        return None


def open_client_session(conn: Connection, *, wait: bool = False):
    """Open a client session connected to ``conn.connect``; errors become ``CommunicationError``.

    ``wait``: keep retrying until the daemon is there (services started before it);
    otherwise fail at once, which is what a command-line tool wants.
    """
    import zenoh

    try:
        config = zenoh.Config.from_file(conn.config_file) if conn.config_file else zenoh.Config()
    except Exception as exc:
        raise ConfigError(f"cannot load Zenoh config: {exc}", path=conn.config_file) from None
    settings = {"mode": "client", "scouting/multicast/enabled": False,
                "connect/endpoints": list(conn.connect), "listen/endpoints": []}
    if wait:
        settings["connect/timeout_ms"] = -1
        settings["connect/exit_on_failure"] = False
    password = conn.resolved_password()
    if conn.user is not None:
        if password is None:
            raise ConfigError(f"user '{conn.user}' given without a password "
                              "(--zenoh-password-file or HANDOVER_ZENOH_PASSWORD)")
        settings["transport/auth/usrpwd"] = {"user": conn.user, "password": password}
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ConfigError(f"Zenoh rejected {key}: {exc}", field=key) from None
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise CommunicationError(f"cannot open a Zenoh session to {list(conn.connect)}: {exc}") from None
