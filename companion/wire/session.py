"""Opening zenoh sessions on explicit endpoints, with multicast scouting off.

Every process of this project (SITL, daemon, mission client, tests) opens its session
through :func:`open_session`, so none of them ever scouts the LAN or listens on 0.0.0.0
unless a config file says so explicitly.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import zenoh

__all__ = ["DEFAULT_SITL_ZENOH_ENDPOINT", "open_session", "session_config"]

#: The SITL's zenoh listen endpoint; the daemon and tests connect to it.
DEFAULT_SITL_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"


def session_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
    extra_json5: dict[str, Any] | None = None,
) -> zenoh.Config:
    """Build a zenoh config with the given endpoints and multicast scouting disabled.

    ``extra_json5`` maps config paths (``"transport/link/tls/root_ca_certificate"``) to values
    and is how TLS and access control are switched on (see the README's security section).
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for path, value in (extra_json5 or {}).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
    extra_json5: dict[str, Any] | None = None,
) -> zenoh.Session:
    """Open a zenoh session (see :func:`session_config`). The caller closes it."""
    return zenoh.open(
        session_config(listen=listen, connect=connect, mode=mode, extra_json5=extra_json5)
    )
