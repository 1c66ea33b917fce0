"""What the daemon writes to its flight log besides the raw streams: the events, the drop
reports, and per control sample the setpoint, the DOB internals and the limit transitions."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any, Protocol

from companion.control.law import ControlOutput
from companion.flight.vehicle import Frame

__all__ = ["DaemonRecorder", "run_telemetry"]

#: ``/telemetry`` period, s (20 Hz).
TELEMETRY_PERIOD_S = 0.05

log = logging.getLogger(__name__)


class _Writer(Protocol):
    def write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None: ...


class DaemonRecorder:
    """Writes through ``writer`` (a :class:`~companion.flightlog.FlightLogWriter`); as the
    flight sequencer's recorder it logs ``/setpoint`` (commanded frames only), ``/dob``,
    ``/pose`` and a ``limit`` event whenever a limit starts or stops firing."""

    def __init__(self, writer: _Writer) -> None:
        self.writer = writer
        self._active_limits: frozenset[str] = frozenset()

    def event(self, t_s: float, kind: str, **fields: Any) -> None:
        self.writer.write("/event", t_s, {"t_s": t_s, "kind": kind, **fields})

    def report(self, report: dict[str, Any]) -> None:
        self.writer.write("/drop_report", time.monotonic(), dict(report))

    def telemetry(self, t_s: float, fields: dict[str, Any]) -> None:
        self.writer.write("/telemetry", t_s, {**fields, "t_s": t_s})

    def on_pose(self, frame: Frame) -> None:
        self.writer.write("/pose", frame.t_s, {"t_s": frame.t_s, **frame.pose.to_log()})

    def on_control(self, frame: Frame, out: ControlOutput, *, commanded: bool) -> None:
        t = frame.t_s
        if commanded:
            self.writer.write("/setpoint", t, out.setpoint.to_log())
        self.writer.write("/dob", t, out.dob.to_log())
        self.log_limits(t, out)

    def log_limits(self, t_s: float, out: ControlOutput) -> None:
        """A ``limit`` event (``state`` on/off) for each limit that started or stopped."""
        now = frozenset(out.limits)
        if now == self._active_limits:
            return
        for name in now - self._active_limits:
            self.event(t_s, "limit", limit=name, state="on")
            log.info("limit %s active", name)
        for name in self._active_limits - now:
            self.event(t_s, "limit", limit=name, state="off")
        self._active_limits = now


async def run_telemetry(link: Any, recorder: DaemonRecorder) -> None:
    """Log the vehicle's telemetry snapshot (``link.state``) at 20 Hz."""
    while True:
        await asyncio.sleep(TELEMETRY_PERIOD_S)
        recorder.telemetry(time.monotonic(), link.state.to_log())
