"""The daemon's telemetry log: the vehicle's state snapshot at 20 Hz."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from companion.flightlog.recorder import FlightRecorder

__all__ = ["run_telemetry"]

#: ``/telemetry`` period, s (20 Hz).
TELEMETRY_PERIOD_S = 0.05


async def run_telemetry(link: Any, recorder: FlightRecorder) -> None:
    """Log the vehicle's telemetry snapshot (``link.state``) at 20 Hz."""
    while True:
        await asyncio.sleep(TELEMETRY_PERIOD_S)
        recorder.telemetry(time.monotonic(), link.state.to_log())
