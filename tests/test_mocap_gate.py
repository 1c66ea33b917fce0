"""The mocap receive gate on synthetic streams: sender clocks against the receive clock, the
jump gate, re-anchoring and the design rate (companion.daemon.mocap_gate)."""

from __future__ import annotations

import math
import random

import pytest

from companion.config import MocapConfig
from companion.daemon.mocap_gate import RATE_BURST_PERIODS, MocapGate
from companion.wire.pose import Pose

TS = 0.01
EPOCH_US = 1_765_000_000_000_000  # a Unix-epoch sender clock (µs)
RX0_S = 5_000.0  # the companion's monotonic clock at the first frame


def _gate(**kw: object) -> MocapGate:
    return MocapGate(MocapConfig(**kw), sample_time_s=TS)  # type: ignore[arg-type]


def _pose(seq: int, t_us: int, z_m: float = 1.0, x_m: float = 0.0) -> Pose:
    return Pose(seq=seq, t_us=t_us, x_m=x_m, y_m=0.0, z_m=z_m)


class Stream:
    """A genuine 100 Hz stream: frame k captured at EPOCH + k·Ts on the sender's clock and
    received 2 ms later (± jitter) on the companion's; ``step_us`` shifts the sender clock."""

    def __init__(self, *, rate_hz: float = 100.0, jitter_s: float = 0.0, seed: int = 0) -> None:
        self.k = 0
        self.period_s = 1.0 / rate_hz
        self.jitter_s = jitter_s
        self.step_us = 0
        self.rng = random.Random(seed)
        self.z_m = 1.0

    def next(self) -> tuple[Pose, float]:
        self.k += 1
        t_s = self.k * self.period_s
        j = self.rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0
        pose = _pose(self.k, EPOCH_US + round(t_s * 1e6) + self.step_us, self.z_m)
        return pose, RX0_S + t_s + 0.002 + abs(j)

    def feed(self, gate: MocapGate, n: int) -> list[str | None]:
        return [gate.check(*self.next()) for _ in range(n)]


def _acquired(gate: MocapGate, stream: Stream) -> None:
    assert stream.feed(gate, 3) == ["acquiring", "acquiring", None]


def test_gate_future_stamp_does_not_lock_out_genuine_frames() -> None:
    """One frame stamped an hour ahead is refused ``future``; the next 494 genuine frames are
    all accepted (the finding: all 494 were refused ``backwards``)."""
    gate, s = _gate(), Stream()
    _acquired(gate, s)
    s.feed(gate, 50)
    pose, t_rx = s.next()
    forged = _pose(10_000, pose.t_us + 3_600_000_000)
    assert gate.check(forged, t_rx) == "future"
    assert s.feed(gate, 494) == [None] * 494
    assert gate.refused["future"] == 1
    assert gate.clock_steps == 0
    assert gate.take_reanchor() is None


def test_gate_forged_future_stream_interleaved_never_takes_over() -> None:
    """A forger sending far-future frames between every genuine frame never re-anchors the
    gate: every accepted genuine frame restarts its run."""
    gate, s = _gate(), Stream()
    _acquired(gate, s)
    forged_refused = 0
    for i in range(300):
        pose, t_rx = s.next()
        assert gate.check(pose, t_rx) is None
        f = _pose(900_000 + i, pose.t_us + 3_600_000_000 + 5_000)
        forged_refused += gate.check(f, t_rx + 0.005) == "future"
    assert forged_refused == 300
    assert gate.clock_steps == 0


def test_gate_forged_first_frame_is_not_the_anchor() -> None:
    """A forged frame before the track exists does not become its anchor: the genuine
    stream is acquired from its own three frames."""
    gate, s = _gate(), Stream()
    pose, t_rx = s.next()
    assert gate.check(_pose(77, pose.t_us + 3_600_000_000, z_m=1e6), t_rx) == "acquiring"
    results = s.feed(gate, 5)
    assert results[-1] is None
    assert gate.offset_s == pytest.approx((EPOCH_US * 1e-6) - (RX0_S + 0.002), abs=1e-3)


@pytest.mark.parametrize("step_s", [-2.0, -0.15, 3.0])
def test_gate_sender_clock_step_is_reanchored(step_s: float) -> None:
    """An NTP step of the mocap host's clock (back 2 s, back 0.15 s within the window, or
    ahead 3 s): after ``reanchor_frames`` consistent frames the gate re-anchors (counted as a
    clock step and reported once), and every later frame is accepted."""
    gate, s = _gate(reanchor_frames=10), Stream()
    _acquired(gate, s)
    s.feed(gate, 100)
    s.step_us = round(step_s * 1e6)
    results = s.feed(gate, 10)
    refused = {"late"} if step_s < -0.25 else {"backwards"} if step_s < 0 else {"future"}
    assert set(results[:9]) == refused, results
    assert results[9] is None
    assert s.feed(gate, 200) == [None] * 200
    assert gate.clock_steps == 1
    r = gate.take_reanchor()
    assert r is not None
    assert r.kind == "clock_step"
    assert r.frames == 10
    assert r.offset_step_s == pytest.approx(step_s, abs=0.01)
    assert gate.take_reanchor() is None


def test_gate_capture_time_on_the_receive_clock_survives_a_clock_step() -> None:
    """The capture time the hover detector differentiates: on the receive clock, it goes on
    at the frame rate across a 2 s step back of the sender's clock once re-anchored (the raw
    stamp steps back 2 s, and the hover's velocity filter would see no time pass)."""
    gate, s = _gate(reanchor_frames=10), Stream()
    _acquired(gate, s)
    s.feed(gate, 100)
    pose, _ = s.next()
    assert gate.check(pose, RX0_S + s.k * s.period_s + 0.002) is None
    before_s, before_us = gate.capture_time_s(pose.t_us), pose.t_us
    s.step_us = -2_000_000
    s.feed(gate, 10)  # the tenth is the re-anchor
    pose, rx_s = s.next()
    assert gate.check(pose, rx_s) is None
    after_s = gate.capture_time_s(pose.t_us)
    assert after_s - before_s == pytest.approx(11 * s.period_s, abs=2e-3)
    assert (pose.t_us - before_us) * 1e-6 == pytest.approx(11 * s.period_s - 2.0, abs=1e-6)


def test_gate_jump_refused_and_never_changes_the_track() -> None:
    """z = 1e6 (and a 0.3 m marker swap) is refused ``jump``; the genuine frames around it
    are accepted, the track is unchanged."""
    gate, s = _gate(), Stream()
    _acquired(gate, s)
    s.feed(gate, 20)
    for z_m in (1e6, 1.3, -1e6):
        pose, t_rx = s.next()
        assert gate.check(_pose(pose.seq, pose.t_us, z_m=z_m), t_rx) == "jump"
        assert s.feed(gate, 3) == [None] * 3
    assert gate.refused["jump"] == 3
    assert gate.reacquired == 0


def test_gate_speed_limit() -> None:
    """With a wide jump gate, a 0.1 m step in one 10 ms frame (10 m/s) is refused ``speed``
    beyond max_speed_m_s = 8 m/s."""
    gate, s = _gate(max_speed_m_s=8.0, max_jump_m=0.5), Stream()
    _acquired(gate, s)
    pose, t_rx = s.next()
    assert gate.check(_pose(pose.seq, pose.t_us, z_m=1.0 + 0.1), t_rx) == "speed"


def test_gate_reacquires_after_long_dropout() -> None:
    """After a 2 s dropout the vehicle is 1.5 m away: the gate widens with the elapsed time
    and accepts it at once. After one 60 m away (a re-zeroed mocap frame) it re-anchors
    after reanchor_frames consistent frames (counted ``reacquired``), never locking out."""
    gate, s = _gate(reanchor_frames=10), Stream()
    _acquired(gate, s)
    s.feed(gate, 50)
    s.k += 200
    s.z_m = 2.5
    assert s.feed(gate, 5) == [None] * 5
    s.k += 200
    s.z_m = 62.5
    results = s.feed(gate, 30)
    assert set(results[:9]) == {"jump"}, results
    assert results[9:] == [None] * 21, results
    assert gate.reacquired == 1
    assert gate.clock_steps == 0
    r = gate.take_reanchor()
    assert r is not None
    assert r.kind == "reacquired"
    assert r.position_step_m == pytest.approx(60.0)


def test_gate_jittered_genuine_stream_all_accepted() -> None:
    """±4 ms of receive jitter and ±3 ms of stamp jitter on a 100 Hz stream: nothing
    refused (no false ``rate``, ``backwards`` or ``jump``)."""
    gate = _gate()
    rng = random.Random(3)
    out = []
    for k in range(1, 3001):
        stamp_s = k * TS + rng.uniform(-0.003, 0.003)
        pose = Pose(
            seq=k,
            t_us=EPOCH_US + round(stamp_s * 1e6),
            x_m=math.sin(k * TS),
            y_m=0.0,
            z_m=1.0 + 0.5 * math.sin(2 * k * TS) + rng.gauss(0.0, 0.001),
        )
        out.append(gate.check(pose, RX0_S + k * TS + 0.002 + rng.uniform(0.0, 0.008)))
    assert out[2:] == [None] * (len(out) - 2)


@pytest.mark.parametrize("phase_s", [0.001, 0.004, 0.005, 0.006, 0.009])
def test_gate_two_publishers_do_not_raise_the_control_rate(phase_s: float) -> None:
    """Two bridges publish the same subject at 100 Hz, ``phase_s`` apart, with their own
    counters: over 10 s at most 10 s / Ts + RATE_BURST_PERIODS + 1 frames are accepted, the
    rest are counted. The same frames sent twice are counted ``duplicate``."""
    gate = _gate()
    accepted = 0
    n = 1000
    for k in range(1, n + 1):
        t_s = k * TS
        for seq, dt_s in ((k, 0.0), (500_000 + k, phase_s)):
            pose = _pose(seq, EPOCH_US + round((t_s + dt_s) * 1e6))
            accepted += gate.check(pose, RX0_S + t_s + dt_s + 0.002) is None
    assert n - 3 <= accepted <= n + RATE_BURST_PERIODS + 1
    assert gate.refused["rate"] + gate.refused["backwards"] >= n - RATE_BURST_PERIODS - 3
    dup, s = _gate(), Stream()
    for _ in range(100):
        pose, t_rx = s.next()
        dup.check(pose, t_rx)
        dup.check(pose, t_rx + 0.0005)
    assert dup.accepted == 98
    assert dup.refused["duplicate"] == 100


def test_gate_flood_is_held_to_the_design_rate() -> None:
    """A publisher at 1 kHz with a consistent clock: at most T/Ts + burst + 1 accepted."""
    gate = _gate()
    for k in range(1, 5001):
        gate.check(_pose(k, EPOCH_US + k * 1000), RX0_S + k * 1e-3)
    assert gate.accepted <= 5.0 / TS + RATE_BURST_PERIODS + 1
    assert gate.accepted >= 5.0 / TS - 5


@pytest.mark.parametrize("rate_hz", [100.0, 85.0, 50.0])
def test_gate_rate_measured(rate_hz: float) -> None:
    """rate_hz is NaN until a second after acquisition, then the accepted frames of the last
    second; it falls to 0 when the stream stops."""
    gate, s = _gate(), Stream(rate_hz=rate_hz)
    pose, t_rx = s.next()
    gate.check(pose, t_rx)
    assert math.isnan(gate.rate_hz(t_rx))
    for _ in range(int(3 * rate_hz)):
        pose, t_rx = s.next()
        gate.check(pose, t_rx)
    assert gate.rate_hz(t_rx) == pytest.approx(rate_hz, abs=1.0)
    assert gate.rate_hz(t_rx + 1.5) == 0.0
