"""The backend a ``[kortex]`` section asks for: the real arm, the fake, or the remote fake."""

from __future__ import annotations

import os
from collections.abc import Mapping

from handover.adapters.kortex.backend import Backend
from handover.adapters.kortex.config import KortexConfig, resolve_credentials

__all__ = ["make_backend"]


def make_backend(config: KortexConfig, *, q0=None,
                 environ: Mapping[str, str] | None = None) -> Backend:
    """A not yet connected backend for ``config.backend``.

    ``kortex`` resolves the credentials now (so a missing variable is reported before any
    motion) and imports kortex_api only on ``connect()``; ``fake`` starts the in-process
    arm at ``q0``; ``fake-remote`` talks to ``handover sim-robot kinova`` at address:port.
    """
    if config.backend == "kortex":
        from handover.adapters.kortex.kortex_backend import KortexBackend
        return KortexBackend(config, resolve_credentials(config, os.environ if environ is None
                                                         else environ))
    if config.backend == "fake":
        from handover.adapters.kortex.fake import FakeGen3
        return FakeGen3(q0, call_timeout_s=config.call_timeout_ms / 1e3)
    from handover.adapters.kortex.fake_server import RemoteFakeBackend
    return RemoteFakeBackend(config.address, config.port,
                             call_timeout_s=config.call_timeout_ms / 1e3,
                             deadman_timeout_s=config.deadman_timeout_s)
