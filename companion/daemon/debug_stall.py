"""``companion/<vehicle>/debug_stall`` ``{"duration_s": S}`` (``debug.allow_stall``): a test
hook that blocks the daemon's event loop for S ≤ 30 s from the control loop's next iteration
(a hung loop: no setpoint, no watchdog feed, no mission reply; MAVSDK's own threads go on, so
the autopilot still sees heartbeats but no setpoints)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from typing import Any

from companion.tasks import AsyncResource

__all__ = ["DebugStallServer"]

log = logging.getLogger(__name__)

MAX_STALL_S = 30.0


class DebugStallServer(AsyncResource):
    """Serves the queryable while entered; ``stall(duration_s)`` runs on the event loop."""

    def __init__(self, *, session: Any, vehicle: str, stall: Callable[[float], None]) -> None:
        self.session = session
        self.key = f"companion/{vehicle}/debug_stall"
        self._stall = stall
        self._queryable: Any = None

    async def __aenter__(self) -> DebugStallServer:
        loop = asyncio.get_running_loop()
        key = self.key

        def on_query(query: Any) -> None:
            try:
                body = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
                duration_s = float(body.get("duration_s", 1.0))
                if not 0.0 < duration_s <= MAX_STALL_S:
                    raise ValueError("duration_s must be in (0, 30]")
            except (ValueError, TypeError, AttributeError) as exc:
                query.reply(key, json.dumps({"accepted": False, "error": str(exc)}))
                return
            loop.call_soon_threadsafe(self._stall, duration_s)
            query.reply(key, json.dumps({"accepted": True, "duration_s": duration_s}))

        self._queryable = self.session.declare_queryable(key, on_query)
        log.warning("debug.allow_stall: serving %s (test hook, not for flight)", key)
        return self

    async def aclose(self) -> None:
        if self._queryable is not None:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()
            self._queryable = None
