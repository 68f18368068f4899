"""Opening Zenoh sessions the same way everywhere: explicit endpoints, scouting off.

Multicast and gossip scouting are disabled, so a session only talks to the
endpoints it is given: ``listen`` to accept peers, ``connect`` to reach them.
A plant and a companion on one machine need no router: one listens, the
other connects. For a router star, run a router and open the others as
``client`` connecting to it. Zenoh traffic is neither authenticated nor encrypted
unless a Zenoh config file (``[zenoh] config_file``) sets up TLS with client
certificates (mTLS) on ``tls/`` endpoints, or access control (docs/security.md).
"""

from __future__ import annotations

import json

import zenoh

__all__ = ["session_config", "open_session"]


def session_config(mode: str = "peer", listen: tuple[str, ...] | list[str] = (), connect: tuple[str, ...] | list[str] = (),
                   config_file: str = "") -> zenoh.Config:
    """A :class:`zenoh.Config` in ``mode`` (peer, client, router) with the given endpoints; a
    ``config_file`` (Zenoh's own JSON5 format) is read first, so TLS, mTLS and access control
    set there apply, and mode, endpoints and scouting are set over it."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def open_session(mode: str = "peer", listen=(), connect=(), config_file: str = "") -> zenoh.Session:
    """Open a session; use it as a context manager so it is closed (or the process hangs at exit)."""
    return zenoh.open(session_config(mode, listen, connect, config_file))
