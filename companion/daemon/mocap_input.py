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
=================  =========================================================

A well-formed pose then passes the receive gate (:class:`~companion.daemon.mocap_gate.MocapGate`:
sender time against the monotonic receive clock, a position/velocity jump gate, the design
rate), which counts what it refuses per reason (``gated`` in :meth:`MocapInput.stats`); a
refused pose is never delivered, so it never steps the law nor reaches the autopilot.

The consumer (the control loop) is event-driven: :meth:`MocapInput.wait_poses` returns every
pose not yet taken, oldest first, so a discrete-time controller steps once per mocap frame even
when two frames arrive together (zenoh batches, a busy core); the loop commands the newest.
The backlog is bounded (``max_backlog`` frames, default 8 = 80 ms at 100 Hz): a consumer that
falls further behind loses the oldest, counted as ``superseded``. :meth:`MocapInput.age_s` is
the stale-mocap failsafe's input.

While entered, a monitor task checks the stream once a second (off the per-pose path) and
raises alarms, each logged (warning) and written to the flight log as a ``mocap_alarm`` event
when it starts, at most every :data:`ALARM_REPEAT_S` while it lasts, and when it ends; the
active ones are in :meth:`MocapInput.stats` (``alarms``):

====================  ===========================================================
alarm                 raised when, over the last second
====================  ===========================================================
``second_publisher``  duplicate, out-of-order or over-rate poses are at least
                      :data:`SECOND_PUBLISHER_FRACTION` of the design rate (a second
                      publisher on the key, or a mocap rate above 1/Ts)
``gated``             poses were refused ``future``, ``late``, ``jump`` or ``speed``
``rate_off``          :meth:`MocapInput.rate_hz` is more than ``mocap.rate_tolerance``
                      off the design's 1/Ts
``clock_step``        the gate re-anchored to a new sender clock offset (held
                      :data:`ALARM_HOLD_S`; also a ``mocap_reanchor`` event)
``reacquired``        the gate re-anchored to a position beyond the jump gate (idem)
====================  ===========================================================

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
from typing import Any, Protocol

import zenoh

from companion.config import MocapConfig
from companion.daemon.mocap_gate import GATE_REASONS, MocapGate
from companion.tasks import AsyncResource, cancel_and_wait
from companion.wire.pose import (
    POSE_FLAG_VALID,
    POSE_MAGIC,
    POSE_RECORD_SIZE_B,
    POSE_SCHEMA_VERSION,
    MalformedPoseError,
    Pose,
    decode_pose,
)

__all__ = [
    "ALARMS",
    "ALARM_HOLD_S",
    "ALARM_REPEAT_S",
    "MALFORMED_REASONS",
    "SECOND_PUBLISHER_FRACTION",
    "MocapInput",
    "ReceivedPose",
]

log = logging.getLogger(__name__)

MALFORMED_REASONS = (
    "size",
    "magic",
    "version",
    "non_finite",
    "quaternion",
    "not_valid",
)

ALARMS = ("second_publisher", "gated", "rate_off", "clock_step", "reacquired")
#: Period of the stream monitor, seconds.
MONITOR_PERIOD_S = 1.0
#: An active alarm is logged again at most this often, seconds.
ALARM_REPEAT_S = 10.0
#: ``clock_step`` and ``reacquired`` stay raised this long after the re-anchor, seconds.
ALARM_HOLD_S = 10.0
#: ``second_publisher`` when duplicate, out-of-order or over-rate poses in the last second
#: reach this fraction of the design rate.
SECOND_PUBLISHER_FRACTION = 0.1


class _Recorder(Protocol):
    def event(self, t_s: float, kind: str, **fields: Any) -> None: ...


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
    """Async context manager: subscribes to ``key`` on ``session`` for its lifetime.

    ``config``: the ``[mocap]`` settings of the receive gate; ``sample_time_s``: the design's
    Ts (the gate's and the rate check's 1/Ts); ``recorder``: where alarms are logged;
    ``monitor_period_s``: how often the monitor task runs :meth:`check_stream` (``None``: no
    task, the caller runs it)."""

    def __init__(
        self,
        *,
        session: zenoh.Session,
        key: str,
        max_backlog: int = 8,
        config: MocapConfig | None = None,
        sample_time_s: float = 0.01,
        recorder: _Recorder | None = None,
        monitor_period_s: float | None = MONITOR_PERIOD_S,
    ) -> None:
        if max_backlog < 1:
            raise ValueError("max_backlog must be ≥ 1")
        self._session = session
        self.key = key
        self._config = config if config is not None else MocapConfig()
        self._gate = MocapGate(self._config, sample_time_s=sample_time_s)
        self._recorder = recorder
        self._lock = threading.Lock()
        self._malformed: Counter[str] = Counter()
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
        self._monitor: asyncio.Task[None] | None = None
        self._monitor_period_s = monitor_period_s
        #: Active alarms (name → what it saw), refreshed by the monitor.
        self.alarms: dict[str, str] = {}
        self._alarm_logged_s: dict[str, float] = {}
        self._refused_seen = dict.fromkeys(GATE_REASONS, 0)
        self._reanchor_at_s: dict[str, float] = {}

    async def __aenter__(self) -> MocapInput:
        self._loop = asyncio.get_running_loop()
        self._subscriber = self._session.declare_subscriber(self.key, self._on_sample)
        if self._monitor_period_s is not None:
            self._monitor = asyncio.create_task(
                self._run_monitor(self._monitor_period_s), name="mocap_monitor"
            )
        log.info("mocap input subscribed to %s", self.key)
        return self

    async def aclose(self) -> None:
        self._closed = True
        await cancel_and_wait(self._monitor)
        self._monitor = None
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
            if pose is None:
                assert reason is not None
                self._malformed[reason] += 1
                return
            if self._gate.check(pose, t_rx_s) is not None:
                return  # counted by the gate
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

    def rate_hz(self) -> float:
        """Accepted-pose rate over the last second, Hz (``NaN`` until a second after the
        first accepted pose): what the control law is stepped at."""
        with self._lock:
            return self._gate.rate_hz(time.monotonic())

    def capture_time_s(self, pose: Pose) -> float:
        """``pose``'s capture time on this host's monotonic clock, s
        (:meth:`MocapGate.capture_time_s`: a step of the mocap host's clock does not step it).
        A float read of the gate's offset: no lock on the hot path."""
        return self._gate.capture_time_s(pose.t_us)

    @property
    def design_rate_hz(self) -> float:
        """The design's 1/Ts, Hz."""
        return self._gate.design_rate_hz

    def stats(self) -> dict[str, Any]:
        g = self._gate
        with self._lock:
            malformed = {r: self._malformed.get(r, 0) for r in MALFORMED_REASONS}
            gated = dict(g.refused)
            accepted, clock_steps, reacquired = g.accepted, g.clock_steps, g.reacquired
            offset_s = g.offset_s
            rate_hz = g.rate_hz(time.monotonic())
        return {
            "accepted": accepted,
            "malformed": malformed,
            "malformed_total": sum(malformed.values()),
            "gated": gated,
            "gated_total": sum(gated.values()),
            "superseded": self._superseded,
            "max_backlog": self._max_backlog_seen,
            "rate_hz": None if math.isnan(rate_hz) else round(rate_hz, 3),
            "design_rate_hz": g.design_rate_hz,
            "clock_offset_s": None if math.isnan(offset_s) else round(offset_s, 6),
            "clock_steps": clock_steps,
            "reacquired": reacquired,
            "alarms": dict(self.alarms),
        }

    # ------------------------------------------------------------ stream monitor
    async def _run_monitor(self, period_s: float) -> None:
        while True:
            await asyncio.sleep(period_s)
            self.check_stream(time.monotonic())

    def check_stream(self, now_s: float) -> dict[str, str]:
        """One monitor pass at monotonic ``now_s`` (the task runs it every
        :data:`MONITOR_PERIOD_S`): refresh :attr:`alarms` from the refusals since the last
        pass, the rate and any re-anchor; log what started, lasts or ended."""
        g = self._gate
        with self._lock:
            refused = dict(g.refused)
            reanchor = g.take_reanchor()
            rate_hz = g.rate_hz(now_s)
        new = {r: refused[r] - self._refused_seen[r] for r in GATE_REASONS}
        self._refused_seen = refused
        design_hz = g.design_rate_hz
        active: dict[str, str] = {}
        if reanchor is not None:
            self._reanchor_at_s[reanchor.kind] = now_s
            log.warning(
                "mocap %s: re-anchored after %d consistent poses (clock offset moved %+.3f s, "
                "position %.3f m)",
                reanchor.kind,
                reanchor.frames,
                reanchor.offset_step_s,
                reanchor.position_step_m,
            )
            self._event(
                now_s,
                "mocap_reanchor",
                reason=reanchor.kind,
                frames=reanchor.frames,
                offset_step_s=reanchor.offset_step_s,
                position_step_m=reanchor.position_step_m,
            )
        extra = new["duplicate"] + new["backwards"] + new["rate"]
        if extra >= SECOND_PUBLISHER_FRACTION * design_hz * MONITOR_PERIOD_S:
            active["second_publisher"] = (
                f"{new['duplicate']} duplicate, {new['backwards']} out-of-order and "
                f"{new['rate']} over-rate poses in {MONITOR_PERIOD_S:g} s: a second publisher "
                f"on {self.key} or a mocap rate above {design_hz:g} Hz"
            )
        bad = {r: new[r] for r in ("future", "late", "jump", "speed") if new[r]}
        if bad:
            active["gated"] = "refused: " + ", ".join(f"{n} {r}" for r, n in bad.items())
        tol = self._config.rate_tolerance
        if not math.isnan(rate_hz) and abs(rate_hz - design_hz) > tol * design_hz:
            active["rate_off"] = (
                f"mocap rate {rate_hz:.1f} Hz, {100 * (rate_hz / design_hz - 1):+.1f} % off "
                f"the design's {design_hz:g} Hz (tolerance {100 * tol:g} %)"
            )
        for kind, at_s in self._reanchor_at_s.items():
            if now_s - at_s < ALARM_HOLD_S:
                n = g.clock_steps if kind == "clock_step" else g.reacquired
                active[kind] = f"{n} re-anchor(s) so far, the last {now_s - at_s:.0f} s ago"
        for name, detail in active.items():
            last_s = self._alarm_logged_s.get(name)
            if last_s is None or now_s - last_s >= ALARM_REPEAT_S:
                state = "on" if name not in self.alarms else "still on"
                log.warning("mocap alarm %s (%s): %s", name, state, detail)
                self._event(now_s, "mocap_alarm", alarm=name, state="on", detail=detail)
                self._alarm_logged_s[name] = now_s
        for name in self.alarms.keys() - active.keys():
            log.info("mocap alarm %s cleared", name)
            self._event(now_s, "mocap_alarm", alarm=name, state="off")
            self._alarm_logged_s.pop(name, None)
        self.alarms = active
        return active

    def _event(self, t_s: float, kind: str, **fields: Any) -> None:
        if self._recorder is not None:
            self._recorder.event(t_s, kind, **fields)
