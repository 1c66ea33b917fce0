"""The flight log's per-sample and event records, written the same way by the daemon and by
the in-process flights: events, drop reports, telemetry, and per control sample the setpoint,
the DOB internals and the limit transitions."""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

from companion.control.law import ControlOutput
from companion.wire.pose import Pose

__all__ = ["FlightRecorder"]

log = logging.getLogger(__name__)


class _Frame(Protocol):
    """A mocap pose and the time (s) it is logged at (:class:`companion.flight.vehicle.Frame`)."""

    @property
    def pose(self) -> Pose: ...

    @property
    def t_s(self) -> float: ...


class _Writer(Protocol):
    def write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None: ...


class FlightRecorder:
    """Writes through ``writer`` (a :class:`~companion.flightlog.FlightLogWriter`, or the
    in-process flights' in-memory log); as the flight sequencer's recorder it logs
    ``/setpoint`` (commanded frames only), ``/dob``, ``/pose``, ``/excitation`` (the frames of
    an identification excitation) and a ``limit`` event whenever a limit starts or stops
    firing — the same topics and fields in the daemon and in-process."""

    def __init__(self, writer: _Writer) -> None:
        self.writer = writer
        self._active_limits: frozenset[str] = frozenset()

    def event(self, t_s: float, kind: str, **fields: Any) -> None:
        self.writer.write("/event", t_s, {"t_s": t_s, "kind": kind, **fields})

    def excitation_start(self, t_s: float, **fields: Any) -> None:
        """The ``identify`` ``start`` event of an identification excitation: ``mode``,
        ``signal``, ``amplitude``, ``duration_s``, ``samples``, ``sample_time_s``,
        ``hover_thrust`` (the one the law uses), ``dob``, ``z_ref_m``, ``max_excursion_m``,
        ``seed``; what ``companion identify`` reads back with the ``/excitation`` samples."""
        self.event(t_s, "identify", action="start", **fields)

    def excitation_end(
        self, t_s: float, *, samples: int, max_excursion_m: float, aborted: str | None
    ) -> None:
        """The ``identify`` ``end`` event: samples excited, largest |z − z_ref| (m), and why
        the excitation stopped early (``None``: it ran to its end)."""
        self.event(
            t_s,
            "identify",
            action="end",
            samples=samples,
            max_excursion_m=max_excursion_m,
            aborted=aborted,
        )

    def report(self, report: dict[str, Any]) -> None:
        self.writer.write("/drop_report", time.monotonic(), dict(report))

    def telemetry(self, t_s: float, fields: dict[str, Any]) -> None:
        self.writer.write("/telemetry", t_s, {**fields, "t_s": t_s})

    def on_pose(self, frame: _Frame) -> None:
        self.writer.write("/pose", frame.t_s, {"t_s": frame.t_s, **frame.pose.to_log()})

    def on_control(self, frame: _Frame, out: ControlOutput, *, commanded: bool) -> None:
        t = frame.t_s
        if commanded:
            self.writer.write("/setpoint", t, out.setpoint.to_log())
        self.writer.write("/dob", t, out.dob.to_log())
        self.log_limits(t, out)

    def on_excitation(self, frame: _Frame, u: float, z_m: float, r: float, u_a1: float) -> None:
        t = frame.t_s
        self.writer.write(
            "/excitation",
            t,
            {"t_s": t, "seq": frame.pose.seq, "r": r, "u": u, "z_m": z_m, "u_a1": u_a1},
        )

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
