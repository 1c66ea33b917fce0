"""Test helper: run ``python -m sitl`` in a subprocess on free loopback ports.

Reusable by any test that needs a real-time vehicle (the SITL's own tests, the daemon's)::

    from tests.sitl_process import running_sitl, sitl_zenoh_session, query_json

    with running_sitl(autopilot="px4", events=True) as sitl:
        url = sitl.mavsdk_url                     # "udpin://127.0.0.1:<free port>"
        with sitl_zenoh_session(sitl) as session:
            state = query_json(session, sitl.state_key)
        events = sitl.read_events()

The process helper itself is the product's :mod:`sitl.process` (re-exported here: free ports,
:class:`SitlHandle`, :func:`running_sitl`); this module adds the zenoh client helpers.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
from typing import Any

from sitl.process import (
    READY_PREFIX,
    SitlHandle,
    SitlStartError,
    free_tcp_port,
    free_udp_port,
    running_sitl,
)

__all__ = [
    "READY_PREFIX",
    "SitlHandle",
    "SitlStartError",
    "free_tcp_port",
    "free_udp_port",
    "query_json",
    "running_sitl",
    "sitl_zenoh_session",
]


@contextlib.contextmanager
def sitl_zenoh_session(handle: SitlHandle) -> Iterator[Any]:
    """A zenoh session connected to the SITL (closed on exit)."""
    from companion.wire.session import open_session

    session = open_session(connect=[handle.zenoh_endpoint])
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def query_json(session: Any, key: str, payload: Any = None, timeout_s: float = 5.0) -> Any:
    """Send one zenoh query (``payload`` JSON-encoded unless bytes) and decode the reply."""
    body = payload if isinstance(payload, bytes | None) else json.dumps(payload).encode()
    deadline = time.monotonic() + timeout_s
    while True:
        kwargs: dict[str, Any] = {"timeout": timeout_s}
        if body is not None:
            kwargs["payload"] = body
        for reply in session.get(key, **kwargs):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        if time.monotonic() > deadline:  # queryable not routed yet: retry briefly
            raise TimeoutError(f"no reply on {key}")
        time.sleep(0.1)
