"""Mocap input: zenoh subscription to ``vicon/<subject>/pose`` handed to asyncio.

zenoh runs subscriber callbacks on its own threads. The callback decodes and validates the
record there (so the event loop only ever sees ready :class:`~companion.wire.pose.Pose` objects)
and hands each good pose to the loop with ``loop.call_soon_threadsafe``, which is cheap.
Malformed poses are counted per reason and ignored:

=================  =========================================================
reason             meaning
=================  =========================================================
``size``           record length is not :data:`~companion.wire.pose.POSE_RECORD_SIZE_B`
``magic``          the magic is not ``b"CPOS"``
``version``        unsupported schema version
``non_finite``     NaN or infinity in a position or quaternion field
``quaternion``     quaternion not of unit norm
``not_valid``      the publisher flagged the frame invalid (tracking lost)
``backwards``      capture timestamp earlier than the last accepted pose
``duplicate``      same sequence number or timestamp as the last accepted pose
=================  =========================================================

The consumer (the control loop) is event-driven: :meth:`MocapInput.wait_poses` returns every
pose not yet taken, oldest first, so a discrete-time controller steps once per mocap frame even
when two frames arrive together (zenoh batches, a busy core); the loop commands the newest.
The backlog is bounded (``max_backlog`` frames, default 8 = 80 ms at 100 Hz): a consumer that
falls further behind loses the oldest, counted as ``superseded``. :meth:`MocapInput.age_s` is
the stale-mocap failsafe's input.

The wait is one bare future per call. Its timeout is one timer that is re-armed only when it
fires (at the deadline of the wait then in progress), not a timer created and cancelled per
frame as ``asyncio.timeout`` would: at 100 Hz with a 0.2 s timeout it fires five times a second
instead of being scheduled a hundred times.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import zenoh

from companion.tasks import AsyncResource
from companion.wire.pose import (
    POSE_FLAG_VALID,
    POSE_MAGIC,
    POSE_RECORD_SIZE_B,
    POSE_SCHEMA_VERSION,
    MalformedPoseError,
    Pose,
    decode_pose,
)

__all__ = ["MALFORMED_REASONS", "MocapInput", "ReceivedPose"]

log = logging.getLogger(__name__)

MALFORMED_REASONS = (
    "size",
    "magic",
    "version",
    "non_finite",
    "quaternion",
    "not_valid",
    "backwards",
    "duplicate",
)


@dataclass(frozen=True, slots=True)
class ReceivedPose:
    """A validated pose and the monotonic time (s) at which the zenoh callback got it."""

    pose: Pose
    t_rx_s: float


def classify(payload: bytes) -> tuple[Pose | None, str | None]:
    """Decode ``payload``; return ``(pose, None)`` or ``(None, reason)``."""
    if len(payload) != POSE_RECORD_SIZE_B:
        return None, "size"
    if payload[:4] != POSE_MAGIC:
        return None, "magic"
    if int.from_bytes(payload[4:6], "little") != POSE_SCHEMA_VERSION:
        return None, "version"
    try:
        pose = decode_pose(payload)
    except MalformedPoseError as exc:
        return None, "non_finite" if "non-finite" in str(exc) else "quaternion"
    if not pose.flags & POSE_FLAG_VALID:
        return None, "not_valid"
    return pose, None


class MocapInput(AsyncResource):
    """Async context manager: subscribes to ``key`` on ``session`` for its lifetime."""

    def __init__(self, *, session: zenoh.Session, key: str, max_backlog: int = 8) -> None:
        if max_backlog < 1:
            raise ValueError("max_backlog must be ≥ 1")
        self._session = session
        self.key = key
        self._lock = threading.Lock()
        self._last_seq: int | None = None
        self._last_t_us: int | None = None
        self._malformed: Counter[str] = Counter()
        self._accepted = 0
        self._superseded = 0
        self._latest: ReceivedPose | None = None
        #: Arrival time (monotonic s) of the last good pose on the zenoh thread: known even
        #: while the event loop is blocked and has not yet been handed the pose.
        self._last_rx_s: float | None = None
        self._pending: deque[ReceivedPose] = deque(maxlen=max_backlog)
        self._max_backlog_seen = 0
        #: The pending wait_poses call's future, its deadline (loop time, s) and the timer.
        self._waiter: asyncio.Future[None] | None = None
        self._deadline = math.inf
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf
        self._loop: asyncio.AbstractEventLoop | None = None
        self._subscriber: Any = None
        self._closed = False

    async def __aenter__(self) -> MocapInput:
        self._loop = asyncio.get_running_loop()
        self._subscriber = self._session.declare_subscriber(self.key, self._on_sample)
        log.info("mocap input subscribed to %s", self.key)
        return self

    async def aclose(self) -> None:
        self._closed = True
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._subscriber is not None:
            try:
                self._subscriber.undeclare()
            except Exception:  # the session may already be closed
                log.debug("undeclaring the mocap subscriber failed", exc_info=True)
            self._subscriber = None

    # ------------------------------------------------------------ zenoh thread
    def _on_sample(self, sample: zenoh.Sample) -> None:
        t_rx_s = time.monotonic()
        pose, reason = classify(sample.payload.to_bytes())
        with self._lock:
            if pose is not None:
                if pose.seq == self._last_seq or pose.t_us == self._last_t_us:
                    reason = "duplicate"
                elif self._last_t_us is not None and pose.t_us < self._last_t_us:
                    reason = "backwards"
            if reason is not None:
                self._malformed[reason] += 1
                return
            assert pose is not None
            self._last_seq, self._last_t_us = pose.seq, pose.t_us
            self._accepted += 1
            self._last_rx_s = t_rx_s
        loop = self._loop
        if loop is not None and not self._closed:
            with contextlib.suppress(RuntimeError):  # loop closed during shutdown
                loop.call_soon_threadsafe(self._deliver, ReceivedPose(pose, t_rx_s))

    # ------------------------------------------------------------ event loop
    def _deliver(self, rp: ReceivedPose) -> None:
        if len(self._pending) == self._pending.maxlen:
            self._superseded += 1  # the deque drops the oldest
        self._pending.append(rp)
        self._max_backlog_seen = max(self._max_backlog_seen, len(self._pending))
        self._latest = rp
        self._resolve()

    def _resolve(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _on_timer(self) -> None:
        """The timeout timer: end the pending wait if its deadline has come, else re-arm."""
        self._timer, self._timer_at = None, math.inf
        if self._waiter is None or self._waiter.done():
            return
        assert self._loop is not None
        if self._loop.time() >= self._deadline - 1e-4:  # call_at may run a hair early
            self._resolve()
        else:
            self._arm_timer()

    def _arm_timer(self) -> None:
        """Make sure a timer fires at or before the pending wait's deadline."""
        if self._timer is not None and self._timer_at <= self._deadline:
            return  # the earlier timer re-arms itself for this deadline when it fires
        if self._timer is not None:
            self._timer.cancel()
        assert self._loop is not None
        self._timer = self._loop.call_at(self._deadline, self._on_timer)
        self._timer_at = self._deadline

    def wake(self) -> None:
        """Make a pending :meth:`wait_poses` return now (empty if no pose is new)."""
        self._resolve()

    async def wait_poses(self, timeout_s: float | None = None) -> list[ReceivedPose]:
        """Every pose not yet taken, oldest first (at most ``max_backlog``); empty if none
        arrives within ``timeout_s``. One consumer: a second concurrent call raises."""
        loop = self._loop
        assert loop is not None, "use MocapInput as an async context manager"
        if self._waiter is not None:
            raise RuntimeError("wait_poses is already being awaited (one consumer only)")
        if not self._pending:
            waiter = self._waiter = loop.create_future()
            if timeout_s is not None:
                self._deadline = loop.time() + timeout_s
                self._arm_timer()
            try:
                await waiter
            finally:
                self._waiter = None
                self._deadline = math.inf
        batch = list(self._pending)
        self._pending.clear()
        return batch

    @property
    def latest(self) -> ReceivedPose | None:
        return self._latest

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the last good pose arrived on the zenoh thread (``inf`` before the
        first), whether or not the event loop has taken it yet."""
        last = self._last_rx_s
        if last is None:
            return float("inf")
        return (time.monotonic() if now_s is None else now_s) - last

    def stats(self) -> dict[str, Any]:
        with self._lock:
            malformed = {r: self._malformed.get(r, 0) for r in MALFORMED_REASONS}
            accepted = self._accepted
        return {
            "accepted": accepted,
            "malformed": malformed,
            "malformed_total": sum(malformed.values()),
            "superseded": self._superseded,
            "max_backlog": self._max_backlog_seen,
        }
