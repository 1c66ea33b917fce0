"""Real-time runner of the SITL: steps the vehicle on the wall clock and serves its I/O.

One thread runs :meth:`RealtimeRunner.run`: every tick (default 4 ms) it advances the vehicle
by the whole physics steps that are due on ``time.monotonic`` (drift-free: the simulated time
tracks ``monotonic() − start`` to within one physics step; if the process stalls for more than
``max_lag_s`` the lag is dropped and logged instead of fast-forwarding), then polls the MAVLink
endpoint (non-blocking), publishes due mocap poses and appends new events. Between ticks it
sleeps in ``select`` on the MAVLink sockets, so a command is handled as soon as it arrives.

zenoh callbacks run on zenoh's threads; they take :attr:`RealtimeRunner.lock` (held while the
vehicle steps or the endpoint touches it) before reading the vehicle.

Events file (``--events FILE``): one JSON object per line, flushed as written, each with
``t_s`` (simulated seconds), ``wall_t_s`` (Unix time), ``source`` (``vehicle``, ``endpoint``,
``fault`` or ``sitl``) and ``kind``. Endpoint kinds: ``command`` (command, name, params with
NaN as null, result, result_name, link, endpoint_handled — true for REQUEST_MESSAGE and the
message-interval commands the endpoint answers itself), ``command_ack`` (a deferred final ack,
e.g. DO_GRIPPER's ACCEPTED after IN_PROGRESS), ``param_set``, ``peer`` (first
heartbeat from a client on a link), ``counts`` (cumulative counts of received
``set_attitude_target``, ``set_position_target_local_ned``, ``vision_position_estimate`` and
``odometry`` messages, written each second while they change and at exit). Vehicle kinds are
whatever ``SimVehicle.events`` holds (``mode``, ``armed``, ``in_air``, ``release_command``,
``payload_released``, ``vision_started``, ...). ``fault`` kind ``fault_request`` records each
fault query and its reply; ``sitl`` kinds ``start`` and ``stop`` (with link packet counters).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import IO, Any, Protocol

from companion.wire.pose import Pose
from sitl.mavlink_endpoint import MavlinkEndpoint
from sitl.mocap_publisher import MocapPublisher

__all__ = ["EventLog", "RealtimeRunner", "state_to_json"]

_log = logging.getLogger(__name__)


class _Vehicle(Protocol):
    events: list[dict[str, Any]]

    def step(self, dt_s: float) -> None: ...

    def mocap_poses(self, *, epoch_offset_us: int | None = None) -> list[Pose]: ...

    def state(self) -> Any: ...


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if hasattr(value, "model_dump"):
        return _jsonable(value.model_dump())
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)


def state_to_json(state: Any) -> dict[str, Any]:
    """A VehicleState (dataclass, pydantic model or mapping) as a JSON-able dict."""
    data = _jsonable(state)
    return data if isinstance(data, dict) else {"state": data}


class EventLog:
    """Append-only JSONL event sink (thread-safe); a no-op without a path."""

    def __init__(self, path: Path | None) -> None:
        self._lock = threading.Lock()
        self._fh: IO[str] | None = path.open("a", encoding="utf-8") if path else None
        self.sim_time_s = 0.0

    def write(self, source: str, event: dict[str, Any]) -> None:
        """Write one event; ``t_s`` defaults to the current simulated time."""
        if self._fh is None:
            return
        record = {"t_s": round(self.sim_time_s, 6), "wall_t_s": round(time.time(), 6),
                  "source": source}
        record.update(_jsonable(event))
        line = json.dumps(record, separators=(",", ":"))
        with self._lock:
            if self._fh is not None:
                self._fh.write(line + "\n")
                self._fh.flush()

    def close(self) -> None:
        """Close the file."""
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None


class RealtimeRunner:
    """Drive ``vehicle`` in real time with its MAVLink endpoint and mocap publisher.

    ``physics_dt_s`` is the vehicle's step quantum (the runner only ever advances it by whole
    multiples); ``tick_s`` the wall-clock period of the loop, seconds.
    """

    def __init__(
        self,
        *,
        vehicle: _Vehicle,
        endpoint: MavlinkEndpoint,
        mocap: MocapPublisher | None,
        events: EventLog,
        physics_dt_s: float,
        tick_s: float = 0.004,
        max_lag_s: float = 0.25,
    ) -> None:
        self.vehicle = vehicle
        self.endpoint = endpoint
        self.mocap = mocap
        self.events = events
        self.lock = threading.RLock()
        self.stop_event = threading.Event()
        self._dt_s = physics_dt_s
        self._tick_s = tick_s
        self._max_lag_s = max_lag_s
        self._steps = 0
        self._events_seen = 0
        self._counts_written: dict[str, int] = {}
        self._next_counts_s = 0.0
        self.overruns = 0
        self.ticks = 0

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds since :meth:`run` started."""
        return self._steps * self._dt_s

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from signal handlers and other threads)."""
        self.stop_event.set()

    def run(self) -> None:
        """Run until :meth:`stop`; returns after writing the final counts."""
        start_s = time.monotonic()
        # Pose.t_us is Unix-epoch µs: the epoch instant of sim time 0, moved on by dropped lag.
        epoch_offset_us = time.time_ns() // 1000 - round(self.sim_time_s * 1e6)
        next_tick_s = start_s
        while not self.stop_event.is_set():
            now_s = time.monotonic()
            due = int((now_s - start_s) / self._dt_s) - self._steps
            lag_s = due * self._dt_s
            if lag_s > self._max_lag_s:
                _log.warning("real-time loop %.3f s behind; dropping the lag", lag_s)
                self.overruns += 1
                start_s += lag_s - self._dt_s
                epoch_offset_us += round((lag_s - self._dt_s) * 1e6)
                due = 1
            with self.lock:
                if due > 0:
                    self.vehicle.step(due * self._dt_s)
                    self._steps += due
                    self.events.sim_time_s = self.sim_time_s
                self.endpoint.poll(now_s)
                poses = self.vehicle.mocap_poses(epoch_offset_us=epoch_offset_us)
                if self.mocap is not None:
                    self.mocap.publish(poses, now_s=now_s)
                self._drain_vehicle_events()
            if now_s >= self._next_counts_s:
                self._next_counts_s = now_s + 1.0
                self._write_counts()
            self.ticks += 1
            next_tick_s += self._tick_s
            if next_tick_s < now_s:
                next_tick_s = now_s + self._tick_s
            self.endpoint.wait_readable(next_tick_s - time.monotonic())
        with self.lock:
            self._drain_vehicle_events()
        self._write_counts()

    def _drain_vehicle_events(self) -> None:
        events = self.vehicle.events
        if len(events) == self._events_seen:
            return
        new = events[self._events_seen :]
        self._events_seen = len(events)
        for event in new:
            self.events.write("vehicle", event)

    def _write_counts(self) -> None:
        counts = dict(self.endpoint.counts)
        if counts != self._counts_written:
            self._counts_written = counts
            self.events.write("endpoint", {"kind": "counts", **counts})
