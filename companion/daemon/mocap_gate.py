"""The mocap receive gate: which well-formed poses the control loop may use.

A pose that decoded cleanly (:func:`companion.daemon.mocap_input.classify`) still may not be
usable: a forged or replayed frame, a sender whose clock stepped, a marker swap, a second
publisher on the same key. :class:`MocapGate` judges each one against the *track*, the state
of the stream accepted so far, and the companion's own monotonic receive clock:

=============  =====================================================================
reason         refused because
=============  =====================================================================
``acquiring``  no track yet: fewer than ``acquire_frames`` consistent poses so far
``duplicate``  same sequence number or sender time as the last accepted pose (or as the
               last pose of a re-anchoring run)
``future``     sender time more than ``timestamp_window_s`` ahead of the receive-time
               estimate (receive time plus the tracked sender-minus-receive offset)
``late``       sender time more than ``timestamp_window_s`` behind that estimate
``backwards``  sender time (within the window) earlier than the last accepted pose's
``rate``       above the design rate 1/Ts: a generic cell-rate check on sender time,
               period Ts and burst tolerance :data:`RATE_BURST_PERIODS` periods
``jump``       position further than ``max_jump_m`` + ½·``max_accel_m_s2``·Δt² from the
               last accepted pose moved on by the tracked velocity for Δt
``speed``      position implying more than ``max_speed_m_s`` since the last accepted pose
=============  =====================================================================

Nothing a refused pose says changes the track, so no single frame can lock the stream out:
the first genuine frame after a forged far-future one is accepted. A lasting change is
accepted by *re-anchoring*: ``reanchor_frames`` consecutive refused poses (``future``,
``late``, ``backwards``, ``jump``, ``speed``) that agree with one another — same clock offset
within the window, increasing sender time, positions within the gate of each other, spanning
at least half their nominal duration on the receive clock — with no pose accepted meanwhile,
become the new track. That is what a clock step on the mocap host (NTP) or a real position
change the gate did not allow (the vehicle carried while untracked, a re-zeroed mocap frame)
looks like. A second publisher interleaved with the genuine stream never re-anchors: every
accepted genuine pose restarts the run. A re-anchor is counted as ``clock_steps`` (the offset
moved by more than the window) or ``reacquired`` (the position did), and reported once
through :meth:`MocapGate.take_reanchor`.

The rate check bounds what the control law sees: over any span T of sender time at most
T/Ts + :data:`RATE_BURST_PERIODS` + 1 poses are accepted, so a second publisher or a flood
cannot raise the control rate; a genuine stream whose stamps jitter by up to
``RATE_BURST_PERIODS``·Ts is never refused ``rate``.

:meth:`MocapGate.rate_hz` is the accepted-pose rate over the last second (receive clock):
the number of poses accepted in it, ``NaN`` until the gate has a track for a full second.

The gate is plain state (no locks, no threads): :class:`~companion.daemon.mocap_input.MocapInput`
calls :meth:`MocapGate.check` under its lock on the zenoh thread, once per well-formed pose;
the accept path allocates nothing but the floats of its arithmetic.

>>> from companion.config import MocapConfig
>>> from companion.wire.pose import Pose
>>> gate = MocapGate(MocapConfig(acquire_frames=1), sample_time_s=0.01)
>>> gate.check(Pose(seq=1, t_us=1_000_000, x_m=0, y_m=0, z_m=1), t_rx_s=50.0) is None
True
>>> gate.check(Pose(seq=2, t_us=3_601_000_000, x_m=0, y_m=0, z_m=1), t_rx_s=50.01)
'future'
>>> gate.check(Pose(seq=3, t_us=1_020_000, x_m=0, y_m=0, z_m=1e6), t_rx_s=50.02)
'jump'
>>> gate.check(Pose(seq=4, t_us=1_030_000, x_m=0, y_m=0, z_m=1), t_rx_s=50.03) is None
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config import MocapConfig
from companion.wire.pose import Pose

__all__ = [
    "GATE_REASONS",
    "RATE_BURST_PERIODS",
    "RATE_WINDOW_S",
    "MocapGate",
    "Reanchor",
]

GATE_REASONS = (
    "acquiring",
    "duplicate",
    "future",
    "late",
    "backwards",
    "rate",
    "jump",
    "speed",
)

#: A run that started with one of these re-anchors the clock (``clock_step``).
_CLOCK_REASONS = frozenset({"future", "late", "backwards"})

#: Burst tolerance of the rate check, design periods: stamps may jitter this much.
RATE_BURST_PERIODS = 2.0
#: Span of :meth:`MocapGate.rate_hz`, seconds.
RATE_WINDOW_S = 1.0
#: Gain of the clock-offset tracker per accepted pose (follows drift, ignores jitter).
_OFFSET_GAIN = 0.01
#: Time constant of the velocity tracker, seconds (5 samples at 100 Hz).
_VELOCITY_TAU_S = 0.05


@dataclass(frozen=True, slots=True)
class Reanchor:
    """One re-anchor: ``kind`` ``clock_step`` or ``reacquired``; receive time (s); how far
    the sender-minus-receive clock offset moved (s) and the position moved (m)."""

    kind: str
    t_rx_s: float
    offset_step_s: float
    position_step_m: float
    frames: int


class MocapGate:
    """Judges each well-formed pose (:meth:`check`); counts refusals per reason."""

    def __init__(self, config: MocapConfig, *, sample_time_s: float) -> None:
        if not sample_time_s > 0.0:
            raise ValueError("sample_time_s must be > 0")
        self._window_s = config.timestamp_window_s
        self._reanchor_n = config.reanchor_frames
        self._acquire_n = config.acquire_frames
        self._max_jump_m = config.max_jump_m
        self._half_accel = 0.5 * config.max_accel_m_s2
        self._max_speed = config.max_speed_m_s
        self._ts = sample_time_s
        self._burst_s = RATE_BURST_PERIODS * sample_time_s
        self.design_rate_hz = 1.0 / sample_time_s
        #: Refused poses per reason (:data:`GATE_REASONS`).
        self.refused = dict.fromkeys(GATE_REASONS, 0)
        self.accepted = 0
        self.clock_steps = 0
        self.reacquired = 0
        # The track: the last accepted pose and what is tracked from the accepted stream.
        self._anchored = False
        self._offset_s = 0.0  # sender clock minus receive clock, s (latency included)
        self._seq = -1
        self._t_us = -1
        self._t_s = 0.0
        self._x = self._y = self._z = 0.0
        self._vx = self._vy = self._vz = 0.0
        self._tat_s = -math.inf  # the rate check's theoretical arrival time (sender s)
        self._anchored_rx_s = math.inf
        # The run of refused poses that agree with one another (a re-anchor candidate).
        self._run_n = 0
        self._run_reason = ""
        self._run_offset_s = 0.0
        self._run_t0_rx_s = 0.0
        self._run_t_s = 0.0
        self._run_seq = self._run_t_us = -1
        self._run_x = self._run_y = self._run_z = 0.0
        self._pending: Reanchor | None = None
        # Receive times of the last accepted poses, for rate_hz (a fixed ring).
        self._ring = [-math.inf] * (int(3.0 * RATE_WINDOW_S / sample_time_s) + 16)
        self._ring_i = 0

    @property
    def offset_s(self) -> float:
        """The tracked sender-minus-receive clock offset, s (``NaN`` before a track)."""
        return self._offset_s if self._anchored else math.nan

    def capture_time_s(self, t_us: int) -> float:
        """A sender time stamp (µs) on the receive clock, s: minus the tracked offset (which
        includes the transport latency, a constant shift), so a re-anchored step of the
        sender's clock does not step it. The raw stamp before a track."""
        offset_s = self._offset_s if self._anchored else 0.0
        return t_us * 1e-6 - offset_s

    # ------------------------------------------------------------------ per pose
    def check(self, pose: Pose, t_rx_s: float) -> str | None:
        """``None``: use ``pose`` (received at monotonic ``t_rx_s``); else the reason it is
        refused (counted)."""
        t_s = pose.t_us * 1e-6
        if not self._anchored:
            return self._candidate(pose, t_rx_s, t_s, "acquiring")
        if pose.seq == self._seq or pose.t_us == self._t_us:
            self.refused["duplicate"] += 1
            return "duplicate"
        d_s = t_s - t_rx_s - self._offset_s
        if d_s > self._window_s:
            return self._candidate(pose, t_rx_s, t_s, "future")
        if d_s < -self._window_s:
            return self._candidate(pose, t_rx_s, t_s, "late")
        dt_s = t_s - self._t_s
        if dt_s < 0.0:
            return self._candidate(pose, t_rx_s, t_s, "backwards")
        if t_s < self._tat_s - self._burst_s:
            self.refused["rate"] += 1
            return "rate"
        ex, ey, ez = pose.x_m - self._x, pose.y_m - self._y, pose.z_m - self._z
        fx, fy, fz = ex - self._vx * dt_s, ey - self._vy * dt_s, ez - self._vz * dt_s
        if (
            math.sqrt(fx * fx + fy * fy + fz * fz)
            > self._max_jump_m + self._half_accel * dt_s * dt_s
        ):
            return self._candidate(pose, t_rx_s, t_s, "jump")
        step_m = math.sqrt(ex * ex + ey * ey + ez * ez)
        if step_m > self._max_speed * max(dt_s, self._ts):
            return self._candidate(pose, t_rx_s, t_s, "speed")
        self._offset_s += _OFFSET_GAIN * (t_s - t_rx_s - self._offset_s)
        if dt_s > 0.0:
            g = min(1.0, dt_s / _VELOCITY_TAU_S)
            self._vx += g * (ex / dt_s - self._vx)
            self._vy += g * (ey / dt_s - self._vy)
            self._vz += g * (ez / dt_s - self._vz)
        self._accept(pose, t_rx_s, t_s)
        return None

    def _accept(self, pose: Pose, t_rx_s: float, t_s: float) -> None:
        self._seq, self._t_us, self._t_s = pose.seq, pose.t_us, t_s
        self._x, self._y, self._z = pose.x_m, pose.y_m, pose.z_m
        tat = self._tat_s
        self._tat_s = (t_s if t_s > tat else tat) + self._ts
        self._run_n = 0
        ring = self._ring
        ring[self._ring_i] = t_rx_s
        self._ring_i = (self._ring_i + 1) % len(ring)
        self.accepted += 1

    def _candidate(self, pose: Pose, t_rx_s: float, t_s: float, reason: str) -> str | None:
        """Refuse ``pose`` for ``reason``, or accept it as the last of a run that re-anchors
        (or first acquires) the track."""
        offset_s = t_s - t_rx_s
        n = self._run_n
        if n > 0 and (pose.seq == self._run_seq or pose.t_us == self._run_t_us):
            self.refused["duplicate"] += 1  # a copy of the run's last pose: run unchanged
            return "duplicate"
        if n > 0:
            dt_s = t_s - self._run_t_s
            dx = pose.x_m - self._run_x
            dy = pose.y_m - self._run_y
            dz = pose.z_m - self._run_z
            consistent = (
                dt_s > 0.0
                and abs(offset_s - self._run_offset_s) <= self._window_s
                and math.sqrt(dx * dx + dy * dy + dz * dz)
                <= self._max_jump_m + self._max_speed * dt_s
            )
            if not consistent:
                n = 0
        if n == 0:
            self._run_reason = reason
            self._run_offset_s = offset_s
            self._run_t0_rx_s = t_rx_s
        else:
            self._run_offset_s += (offset_s - self._run_offset_s) / (n + 1)
        n += 1
        self._run_n = n
        self._run_t_s = t_s
        self._run_seq, self._run_t_us = pose.seq, pose.t_us
        self._run_x, self._run_y, self._run_z = pose.x_m, pose.y_m, pose.z_m
        needed = self._reanchor_n if self._anchored else self._acquire_n
        span_ok = t_rx_s - self._run_t0_rx_s >= 0.5 * (needed - 1) * self._ts
        if n >= needed and span_ok:
            self._reanchor(pose, t_rx_s, t_s, n)
            return None
        self.refused[reason] += 1
        return reason

    def _reanchor(self, pose: Pose, t_rx_s: float, t_s: float, n: int) -> None:
        if self._anchored:
            offset_step_s = self._run_offset_s - self._offset_s
            dx, dy, dz = pose.x_m - self._x, pose.y_m - self._y, pose.z_m - self._z
            position_step_m = math.sqrt(dx * dx + dy * dy + dz * dz)
            if abs(offset_step_s) > self._window_s or self._run_reason in _CLOCK_REASONS:
                kind = "clock_step"
                self.clock_steps += 1
            else:
                kind = "reacquired"
                self.reacquired += 1
            self._pending = Reanchor(kind, t_rx_s, offset_step_s, position_step_m, n)
        self._anchored = True
        self._anchored_rx_s = min(self._anchored_rx_s, t_rx_s)
        self._offset_s = self._run_offset_s
        self._vx = self._vy = self._vz = 0.0
        self._tat_s = -math.inf
        self._accept(pose, t_rx_s, t_s)

    # ------------------------------------------------------------------ queries
    def take_reanchor(self) -> Reanchor | None:
        """The re-anchor since the last call (the newest, if several), once."""
        r, self._pending = self._pending, None
        return r

    def rate_hz(self, now_s: float) -> float:
        """Poses accepted in the last :data:`RATE_WINDOW_S` before monotonic ``now_s``, per
        second; ``NaN`` until the track is a full window old."""
        if now_s - self._anchored_rx_s < RATE_WINDOW_S:
            return math.nan
        since_s = now_s - RATE_WINDOW_S
        return sum(1 for t in self._ring if since_s < t <= now_s) / RATE_WINDOW_S
