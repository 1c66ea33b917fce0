"""Faults injected into the real-time SITL on demand.

Faults are requested at runtime through the zenoh queryable ``sitl/<subject>/fault``
(``<subject>`` is the mocap subject, default ``drone1``). The query payload is one JSON object;
the reply is one JSON object.

=====================  ==============================================  =======================
``fault``              other fields                                    effect
=====================  ==============================================  =======================
``mocap_dropout``      ``duration_s`` (0, 600]                          no poses are published
``mavlink_loss``       ``fraction`` [0, 1], ``duration_s``              each MAVLink packet, in
                                                                       either direction, is
                                                                       dropped with that
                                                                       probability (seeded RNG)
``mavlink_latency``    ``latency_s`` [0, 5], ``duration_s``             every MAVLink packet, in
                                                                       either direction, is
                                                                       delayed by ``latency_s``
``link_cut``           ``duration_s``                                   no MAVLink packet passes,
                                                                       either direction
``malformed_poses``    ``duration_s``, ``rate_hz`` (0, 10000]           garbage records are
                       (default 1000)                                  published on the pose key
                                                                       beside the real poses
``forged_pose``        ``count`` [1, 1000] (default 1),                the next ``count`` real
                       ``t_offset_s`` (default 3600), ``dz_m``         poses are each followed
                       (default 0), ``seq_offset`` (default 10**6)      by a forged copy: sender
                                                                       time moved by
                                                                       ``t_offset_s``, z by
                                                                       ``dz_m``, seq by
                                                                       ``seq_offset``
``second_publisher``   ``duration_s``, ``phase_s`` [0, 0.1]            every real pose is also
                       (default 0.005), ``seq_offset`` (default        published by a second
                       10**6)                                          publisher: its own
                                                                       counter, stamped
                                                                       ``phase_s`` later
``clear``              —                                               ends every active fault
=====================  ==============================================  =======================

Reply on success: ``{"accepted": true, "fault": "<name>", "until_s": <monotonic end>,
"active": {...}}`` where ``active`` maps each active fault to its remaining seconds. Reply on a
bad request: ``{"accepted": false, "error": "<why>"}``. Requesting a fault that is already
active replaces it (new parameters, new end time).

All times are seconds on the SITL host's ``time.monotonic`` clock. The class is thread-safe:
the zenoh callback thread applies requests while the real-time loop reads the state.

>>> faults = FaultInjector(seed=1)
>>> reply = faults.apply_json(b'{"fault": "link_cut", "duration_s": 2.0}', now_s=10.0)
>>> reply["accepted"], faults.link_cut(now_s=11.0), faults.link_cut(now_s=12.5)
(True, True, False)
>>> faults.apply_json(b'{"fault": "warp_drive"}', now_s=0.0)["accepted"]
False
"""

from __future__ import annotations

import json
import logging
import random
import struct
import threading
from dataclasses import dataclass, replace
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from companion.wire.pose import POSE_MAGIC, POSE_RECORD_SIZE_B, Pose

__all__ = [
    "FaultInjector",
    "FaultRequest",
    "dump_reply",
]

_log = logging.getLogger(__name__)

_MAX_DURATION_S = 600.0


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MocapDropout(_Base):
    """No poses are published for ``duration_s`` seconds."""

    fault: Literal["mocap_dropout"]
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)


class MavlinkLoss(_Base):
    """Each MAVLink packet is dropped with probability ``fraction`` (both directions)."""

    fault: Literal["mavlink_loss"]
    fraction: float = Field(ge=0.0, le=1.0)
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)


class MavlinkLatency(_Base):
    """Each MAVLink packet is delayed by ``latency_s`` seconds (both directions)."""

    fault: Literal["mavlink_latency"]
    latency_s: float = Field(ge=0.0, le=5.0)
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)


class LinkCut(_Base):
    """No MAVLink packet passes in either direction for ``duration_s`` seconds."""

    fault: Literal["link_cut"]
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)


class MalformedPoses(_Base):
    """Garbage is published on the pose key at ``rate_hz`` for ``duration_s`` seconds."""

    fault: Literal["malformed_poses"]
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)
    rate_hz: float = Field(default=1000.0, gt=0.0, le=10_000.0)


class ForgedPose(_Base):
    """The next ``count`` poses are each followed by a forged copy (an attacker on the key)."""

    fault: Literal["forged_pose"]
    count: int = Field(default=1, ge=1, le=1000)
    t_offset_s: float = Field(default=3600.0, ge=-1e7, le=1e7)
    dz_m: float = Field(default=0.0, ge=-1e7, le=1e7)
    seq_offset: int = Field(default=1_000_000, ge=0, lt=2**32)


class SecondPublisher(_Base):
    """A second publisher of the same subject for ``duration_s`` (two bridges on one key)."""

    fault: Literal["second_publisher"]
    duration_s: float = Field(gt=0.0, le=_MAX_DURATION_S)
    phase_s: float = Field(default=0.005, ge=0.0, le=0.1)
    seq_offset: int = Field(default=1_000_000, ge=0, lt=2**32)


class ClearFaults(_Base):
    """End every active fault."""

    fault: Literal["clear"]


FaultRequest = Annotated[
    MocapDropout
    | MavlinkLoss
    | MavlinkLatency
    | LinkCut
    | MalformedPoses
    | ForgedPose
    | SecondPublisher
    | ClearFaults,
    Field(discriminator="fault"),
]
_REQUEST_ADAPTER: TypeAdapter[FaultRequest] = TypeAdapter(FaultRequest)


_TimedFault = (
    MocapDropout | MavlinkLoss | MavlinkLatency | LinkCut | MalformedPoses | SecondPublisher
)


@dataclass(frozen=True, slots=True)
class _Active:
    request: _TimedFault
    until_s: float


class FaultInjector:
    """Holds the active faults and answers the real-time loop's questions about them.

    ``seed`` seeds the packet-loss and garbage generators so a fault run is repeatable.
    """

    def __init__(self, *, seed: int = 0) -> None:
        self._lock = threading.Lock()
        self._active: dict[str, _Active] = {}
        self._rng = random.Random(seed)
        self._forged: ForgedPose | None = None
        self._forged_left = 0
        self.history: list[dict[str, Any]] = []

    # -- requests -------------------------------------------------------------------------

    def apply_json(self, payload: bytes | str | None, *, now_s: float) -> dict[str, Any]:
        """Validate and apply one JSON request; return the JSON-able reply (never raises)."""
        if not payload:
            return {"accepted": False, "error": "empty request: send a JSON object"}
        try:
            request = _REQUEST_ADAPTER.validate_json(payload)
        except ValidationError as exc:
            errors = "; ".join(
                f"{'.'.join(str(p) for p in err['loc']) or 'request'}: {err['msg']}"
                for err in exc.errors()
            )
            return {"accepted": False, "error": errors}
        return self.apply(request, now_s=now_s)

    def apply(self, request: FaultRequest, *, now_s: float) -> dict[str, Any]:
        """Apply a validated request; return the JSON-able reply."""
        with self._lock:
            if isinstance(request, ClearFaults):
                self._active.clear()
                self._forged, self._forged_left = None, 0
                until_s = now_s
            elif isinstance(request, ForgedPose):
                self._forged, self._forged_left = request, request.count
                until_s = now_s
            else:
                until_s = now_s + request.duration_s
                self._active[request.fault] = _Active(request=request, until_s=until_s)
            record = {"fault": request.fault, "t_s": now_s, **request.model_dump()}
            self.history.append(record)
            active = self._remaining(now_s)
        _log.info("fault %s applied until %.3f s: %s", request.fault, until_s, request)
        return {"accepted": True, "fault": request.fault, "until_s": until_s, "active": active}

    def active(self, *, now_s: float) -> dict[str, float]:
        """Map each active fault name to its remaining seconds."""
        with self._lock:
            return self._remaining(now_s)

    def _remaining(self, now_s: float) -> dict[str, float]:
        return {
            name: round(item.until_s - now_s, 6)
            for name, item in self._active.items()
            if item.until_s > now_s
        }

    def _get(self, name: str, now_s: float) -> _Active | None:
        item = self._active.get(name)
        if item is None:
            return None
        if item.until_s <= now_s:
            with self._lock:
                if self._active.get(name) is item:
                    del self._active[name]
            _log.info("fault %s ended", name)
            return None
        return item

    # -- questions from the real-time loop ------------------------------------------------

    def mocap_dropout(self, *, now_s: float) -> bool:
        """Whether poses must be withheld now."""
        return self._get("mocap_dropout", now_s) is not None

    def link_cut(self, *, now_s: float) -> bool:
        """Whether the MAVLink link is cut now."""
        return self._get("link_cut", now_s) is not None

    def drop_packet(self, *, now_s: float) -> bool:
        """Whether to drop one MAVLink packet (cut link, or a loss draw)."""
        if self.link_cut(now_s=now_s):
            return True
        item = self._get("mavlink_loss", now_s)
        if item is None:
            return False
        assert isinstance(item.request, MavlinkLoss)
        return self._rng.random() < item.request.fraction

    def latency_s(self, *, now_s: float) -> float:
        """Added MAVLink latency now, seconds (0 when no latency fault is active)."""
        item = self._get("mavlink_latency", now_s)
        if item is None:
            return 0.0
        assert isinstance(item.request, MavlinkLatency)
        return item.request.latency_s

    def malformed_rate_hz(self, *, now_s: float) -> float:
        """Rate of garbage pose records to publish now, hertz (0 when none)."""
        item = self._get("malformed_poses", now_s)
        if item is None:
            return 0.0
        assert isinstance(item.request, MalformedPoses)
        return item.request.rate_hz

    def extra_poses(self, pose: Pose, *, now_s: float) -> list[Pose]:
        """The poses published after the real ``pose``: a second publisher's copy and a
        forged one, while those faults are active."""
        out: list[Pose] = []
        item = self._get("second_publisher", now_s)
        if item is not None:
            assert isinstance(item.request, SecondPublisher)
            r = item.request
            out.append(
                replace(
                    pose,
                    seq=(pose.seq + r.seq_offset) & 0xFFFFFFFF,
                    t_us=pose.t_us + round(r.phase_s * 1e6),
                )
            )
        with self._lock:
            forged = self._forged if self._forged_left > 0 else None
            if forged is not None:
                self._forged_left -= 1
        if forged is not None:
            out.append(
                replace(
                    pose,
                    seq=(pose.seq + forged.seq_offset) & 0xFFFFFFFF,
                    t_us=pose.t_us + round(forged.t_offset_s * 1e6),
                    z_m=pose.z_m + forged.dz_m,
                )
            )
        return out

    def garbage_record(self) -> bytes:
        """One malformed pose payload: wrong size, bad magic, NaN or denormalised quaternion."""
        kind = self._rng.randrange(4)
        if kind == 0:
            return self._rng.randbytes(self._rng.randrange(0, 3 * POSE_RECORD_SIZE_B))
        if kind == 1:
            return b"XPOS" + self._rng.randbytes(POSE_RECORD_SIZE_B - 4)
        if kind == 2:
            values = (float("nan"), 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
        else:
            values = (0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0)
        return struct.pack("<4sHHIq7d", POSE_MAGIC, 1, 1, 0, 0, *values)


def dump_reply(reply: dict[str, Any]) -> bytes:
    """Encode a reply as compact JSON bytes."""
    return json.dumps(reply, separators=(",", ":")).encode()
