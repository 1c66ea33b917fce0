"""MocapInput with the receive gate, in real time: poses played from a thread into the
subscriber callback (as zenoh's threads do), a consumer stepping every delivered pose as the
control loop does; the stream monitor's alarms, in status and in the flight-log events."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import pytest

from companion.daemon.mocap_input import MocapInput
from companion.wire.pose import Pose, encode_pose


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


class _FakeSession:
    def __init__(self) -> None:
        self.callback: Callable[[Any], None] | None = None

    def declare_subscriber(self, key: str, callback: Callable[[Any], None]) -> Any:
        self.callback = callback
        return self

    def undeclare(self) -> None:
        self.callback = None


class _Events:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def event(self, t_s: float, kind: str, **fields: Any) -> None:
        self.events.append((kind, fields))

    def alarms(self, name: str, state: str = "on") -> int:
        return sum(
            1
            for kind, f in self.events
            if kind == "mocap_alarm" and f["alarm"] == name and f["state"] == state
        )


#: One scheduled publication: seconds after the start, sequence number, sender-clock offset
#: (s, added to the wall clock at send time), z (m).
Publication = tuple[float, int, float, float]


def _play(session: _FakeSession, schedule: Sequence[Publication]) -> None:
    """Call the subscriber at each scheduled time, ``t_us`` the scheduled (capture) time on
    the wall clock plus the publication's offset, as a mocap bridge stamps a camera frame."""
    t0, wall0_us = time.monotonic(), time.time_ns() // 1000
    for at_s, seq, offset_s, z_m in schedule:
        delay = t0 + at_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_us = wall0_us + round((at_s + offset_s) * 1e6)
        assert session.callback is not None
        session.callback(_Sample(encode_pose(Pose(seq=seq, t_us=t_us, x_m=0, y_m=0, z_m=z_m))))


@dataclass
class _Run:
    poses: list[Pose] = field(default_factory=list)
    #: At each probe time: (rate_hz(), the alarms of a monitor pass).
    probes: list[tuple[float, dict[str, str]]] = field(default_factory=list)


async def _consume(mocap: MocapInput, stop: threading.Event, probe_at_s: list[float]) -> _Run:
    """Every pose handed over, as the control loop steps them; a monitor pass (the input's
    own task is off in these tests) at each of ``probe_at_s`` (s after the start)."""
    run, t0, probes = _Run(), time.monotonic(), sorted(probe_at_s)
    while not stop.is_set():
        run.poses.extend(rp.pose for rp in await mocap.wait_poses(timeout_s=0.05))
        if probes and time.monotonic() - t0 >= probes[0]:
            probes.pop(0)
            run.probes.append((mocap.rate_hz(), mocap.check_stream(time.monotonic())))
    run.poses.extend(rp.pose for rp in await mocap.wait_poses(timeout_s=0.05))
    return run


def _input(session: _FakeSession, rec: _Events) -> MocapInput:
    return MocapInput(
        session=session,  # type: ignore[arg-type]
        key="k",
        recorder=rec,
        monitor_period_s=None,
    )


async def _run(
    mocap: MocapInput,
    session: _FakeSession,
    schedule: list[Publication],
    probe_at_s: Sequence[float] = (),
) -> _Run:
    stop = threading.Event()
    consumer = asyncio.create_task(_consume(mocap, stop, list(probe_at_s)))

    def play() -> None:
        try:
            _play(session, schedule)
        finally:
            stop.set()

    await asyncio.to_thread(play)
    return await consumer


def _stream(duration_s: float, rate_hz: float = 100.0, seq0: int = 1) -> list[Publication]:
    n = round(duration_s * rate_hz)
    return [(k / rate_hz, seq0 + k, 0.0, 1.0) for k in range(n)]


async def test_mocap_input_two_publishers_keep_the_control_rate() -> None:
    """Two publishers of the subject at 100 Hz each, interleaved (5 ms apart, their own
    counters), for 2.5 s: the consumer is handed ≈100 poses a second, not 200; rate_hz() says
    100 Hz; the monitor raises ``second_publisher`` and logs it once while it lasts."""
    session, rec = _FakeSession(), _Events()
    schedule = sorted(
        _stream(2.5) + [(t + 0.005, seq + 100_000, 0.0, z) for t, seq, _, z in _stream(2.5)]
    )
    async with _input(session, rec) as mocap:
        run = await _run(mocap, session, schedule, probe_at_s=(1.0, 1.5, 2.0))
        stats = mocap.stats()
    assert len(run.poses) <= 253, len(run.poses)
    assert stats["accepted"] <= 253, stats
    # Every genuine pose of one publisher is used, unless it came too late to be (a starved
    # machine: the player's thread or the consumer stalled beyond timestamp_window_s).
    assert stats["accepted"] + stats["gated"]["late"] >= 248, stats
    (_, first), (rate_hz, _second), (_, third) = run.probes
    assert 95.0 <= rate_hz <= 105.0, rate_hz
    assert "second_publisher" in first, run.probes
    assert "second_publisher" in third, run.probes
    assert rec.alarms("second_publisher") == 1, rec.events
    g = stats["gated"]
    assert g["rate"] + g["backwards"] + g["duplicate"] >= 240, g


async def test_mocap_input_forged_future_pose_then_genuine_all_delivered() -> None:
    """A pose stamped an hour ahead (z = 1e6), then a second of genuine poses: every genuine
    pose is handed over (the forged one never), counted ``future`` and alarmed ``gated``."""
    session, rec = _FakeSession(), _Events()
    forged = (0.205, 999_999, 3600.0, 1e6)
    schedule = [
        *_stream(0.2),
        forged,
        *[(t + 0.2, s, o, z) for t, s, o, z in _stream(1.0, seq0=21)],
    ]
    async with _input(session, rec) as mocap:
        run = await _run(mocap, session, schedule, probe_at_s=(0.5, 1.0))
        stats = mocap.stats()
    genuine = [s for _, s, o, _ in schedule if o == 0.0]
    delivered = [p.seq for p in run.poses]
    # The first two acquire the track; every later genuine pose is handed over, in order,
    # but those refused for arriving too late or superseded in the backlog (only on a
    # starved machine).
    assert delivered == [s for s in genuine[2:] if s in set(delivered)]
    assert stats["accepted"] == len(genuine) - 2 - stats["gated"]["late"], stats
    assert len(delivered) == stats["accepted"] - stats["superseded"], stats
    assert all(p.z_m == 1.0 for p in run.poses)
    assert stats["gated"]["future"] == 1
    (_, first), (_, second) = run.probes
    assert "gated" in first, run.probes
    assert "gated" not in second, run.probes
    assert rec.alarms("gated") == 1
    assert rec.alarms("gated", "off") == 1


@pytest.mark.parametrize(("rate_hz", "off"), [(85.0, True), (100.0, False)])
async def test_mocap_input_rate_measured_and_warned(rate_hz: float, off: bool) -> None:
    """rate_hz() is NaN before a second of track, then the accepted rate; at 85 Hz (15 % off
    the design's 100 Hz) the monitor raises ``rate_off`` in status and the flight log, and
    clears it (logged ``off``) a second after the stream is back at 100 Hz."""
    session, rec = _FakeSession(), _Events()
    schedule = _stream(1.6, rate_hz)
    schedule += [(1.6 + t, 5000 + s, 0.0, z) for t, s, _, z in _stream(1.6)]
    async with _input(session, rec) as mocap:
        assert math.isnan(mocap.rate_hz())
        run = await _run(mocap, session, schedule, probe_at_s=(0.5, 1.5, 3.0))
    (early, _), (measured, alarms), (back, after) = run.probes
    assert math.isnan(early)
    assert measured == pytest.approx(rate_hz, abs=3.0)
    assert back == pytest.approx(100.0, abs=3.0)
    assert ("rate_off" in alarms) is off
    assert "rate_off" not in after
    assert rec.alarms("rate_off") == int(off)
    assert rec.alarms("rate_off", "off") == int(off)


async def test_mocap_input_ntp_step_back_reanchored_and_alarmed() -> None:
    """The mocap host's clock steps back 2 s mid-stream: the first reanchor_frames − 1 poses
    after the step are refused ``late``, every later one is handed over; the monitor raises
    ``clock_step`` and logs a ``mocap_reanchor`` event with the step."""
    session, rec = _FakeSession(), _Events()
    schedule = [(t, s, 0.0 if t < 0.5 else -2.0, z) for t, s, _, z in _stream(1.2)]
    async with _input(session, rec) as mocap:
        run = await _run(mocap, session, schedule, probe_at_s=(0.9,))
        stats = mocap.stats()
    after = [s for t, s, _, _ in schedule if t >= 0.5]
    delivered = [p.seq for p in run.poses]
    assert delivered[-len(after) + 9 :] == after[9:]
    assert not set(after[:9]) & set(delivered)
    assert stats["gated"]["late"] == 9
    assert stats["clock_steps"] == 1
    ((_, alarms),) = run.probes
    assert "clock_step" in alarms, alarms
    (reanchor,) = [f for kind, f in rec.events if kind == "mocap_reanchor"]
    assert reanchor["reason"] == "clock_step"
    assert reanchor["offset_step_s"] == pytest.approx(-2.0, abs=0.02)
