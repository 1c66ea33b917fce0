"""MocapInput.wait_poses: its one re-armed timeout timer, wake-ups and cancellation, with the
zenoh subscription swapped for a fake that calls the callback from a thread (as zenoh does)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from companion.config import MocapConfig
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
    """Records the subscriber callback; ``publish`` calls it on a new thread."""

    def __init__(self) -> None:
        self.callback: Callable[[Any], None] | None = None

    def declare_subscriber(self, key: str, callback: Callable[[Any], None]) -> Any:
        self.callback = callback
        return self

    def undeclare(self) -> None:
        self.callback = None

    def publish(self, seq: int, delay_s: float = 0.0) -> threading.Thread:
        def run() -> None:
            time.sleep(delay_s)
            assert self.callback is not None
            t_us = time.time_ns() // 1000  # stamped when sent, as a bridge would
            self.callback(_Sample(encode_pose(Pose(seq=seq, t_us=t_us, x_m=0, y_m=0, z_m=1))))

        t = threading.Thread(target=run)
        t.start()
        return t


def _input(session: _FakeSession) -> MocapInput:
    """These tests are about the wait, not the gate: every pose is used from the first, at
    up to 1 kHz."""
    return MocapInput(
        session=session,  # type: ignore[arg-type]
        key="k",
        config=MocapConfig(acquire_frames=1),
        sample_time_s=0.001,
    )


async def test_wait_poses_timeout_after_many_short_waits() -> None:
    """After 30 waits ended by poses, a wait with no pose still times out on time."""
    session = _FakeSession()
    async with _input(session) as mocap:
        for seq in range(1, 31):
            t = session.publish(seq, delay_s=0.003)
            (rp,) = await mocap.wait_poses(timeout_s=0.2)
            assert rp.pose.seq == seq
            t.join()
        t0 = time.monotonic()
        assert await mocap.wait_poses(timeout_s=0.1) == []
        elapsed_s = time.monotonic() - t0
        assert 0.099 <= elapsed_s < 0.3


async def test_wait_poses_returns_at_once_with_a_backlog() -> None:
    """Poses that came while nobody waited are returned without waiting, oldest first."""
    session = _FakeSession()
    async with _input(session) as mocap:
        for seq in (1, 2, 3):
            session.publish(seq).join()
        await asyncio.sleep(0.05)  # the call_soon_threadsafe hand-offs run
        t0 = time.monotonic()
        got = await mocap.wait_poses(timeout_s=5.0)
        assert [rp.pose.seq for rp in got] == [1, 2, 3]
        assert time.monotonic() - t0 < 0.05


async def test_wait_poses_woken_empty_and_single_consumer() -> None:
    """wake() ends a pending wait with no pose; a second concurrent wait is refused."""
    session = _FakeSession()
    async with _input(session) as mocap:
        task = asyncio.create_task(mocap.wait_poses(timeout_s=5.0))
        await asyncio.sleep(0.02)
        with pytest.raises(RuntimeError):
            await mocap.wait_poses(timeout_s=0.1)
        mocap.wake()
        assert await asyncio.wait_for(task, 1.0) == []


async def test_wait_poses_cancelled_then_usable() -> None:
    """A cancelled wait leaves the input usable: the next wait gets the next pose."""
    session = _FakeSession()
    async with _input(session) as mocap:
        task = asyncio.create_task(mocap.wait_poses(timeout_s=5.0))
        await asyncio.sleep(0.02)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        t = session.publish(1, delay_s=0.01)
        (rp,) = await mocap.wait_poses(timeout_s=1.0)
        assert rp.pose.seq == 1
        t.join()
