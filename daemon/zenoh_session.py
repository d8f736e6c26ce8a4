"""Opening the daemon's Zenoh session: config file, then the profile, then the command line.

Precedence, lowest first: Zenoh's defaults, the JSON5 file named by ``[zenoh]
config_file``, the profile's ``mode``/``listen``/``connect``/``multicast_scouting``,
and finally ``--zenoh-listen`` / ``--zenoh-connect``. Multicast scouting is off unless the
profile turns it on: explicit endpoints link in well under a second, while multicast
discovery can take minutes or silently find nothing in containers (ecosystem.md §7.2).

Zenoh's runtime does not survive ``fork()``, so open the session only after the rt-loop
child process has been started; and close it explicitly (``close_session``) before the
interpreter exits, or a Python-callback subscriber under traffic hangs the exit.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from handover.daemon.profile import ZenohConfig
from handover.errors import CommunicationError, ConfigError

__all__ = ["build_config", "open_session", "close_session"]


def build_config(zenoh_cfg: ZenohConfig, *, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None):
    """A ``zenoh.Config`` from the profile section plus command-line endpoint overrides."""
    import zenoh

    if zenoh_cfg.config_file:
        try:
            config = zenoh.Config.from_file(zenoh_cfg.config_file)
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ConfigError(f"cannot load Zenoh config: {exc}",
                              path=zenoh_cfg.config_file) from None
    else:
        config = zenoh.Config()
    endpoints = {
        "listen/endpoints": list(listen if listen is not None else zenoh_cfg.listen),
        "connect/endpoints": list(connect if connect is not None else zenoh_cfg.connect),
    }
    settings = {"mode": zenoh_cfg.mode,
                "scouting/multicast/enabled": zenoh_cfg.multicast_scouting, **endpoints}
    for key, value in settings.items():
        if key.endswith("endpoints") and not value and zenoh_cfg.config_file:
            continue  # keep the file's endpoints unless the profile or CLI names some
        try:
            config.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ConfigError(f"Zenoh rejected {key} = {value!r}: {exc}",
                              field=f"zenoh.{key.split('/')[0]}") from None
    return config


def open_session(zenoh_cfg: ZenohConfig, *, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None):
    """Open the session; a port in use or a bad endpoint becomes a ``CommunicationError``."""
    import zenoh

    config = build_config(zenoh_cfg, listen=listen, connect=connect)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise CommunicationError(
            f"cannot open the Zenoh session (listen {list(listen or zenoh_cfg.listen)}, "
            f"connect {list(connect or zenoh_cfg.connect)}): {exc}") from None


def close_session(session, declared: Sequence[object] = ()) -> None:
    """Undeclare everything, then close the session: the deterministic end that avoids
    the interpreter-exit hang of callback subscribers. Safe to call twice."""
    for entity in reversed(list(declared)):
        try:
            entity.undeclare()
        except Exception:  # already undeclared or the session is gone: nothing to undo
            pass
    if session is not None and not session.is_closed():
        session.close()
