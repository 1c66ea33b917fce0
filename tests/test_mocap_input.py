"""Mocap input over real zenoh on loopback: good poses delivered, malformed ones counted."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections.abc import Iterator

import pytest
import zenoh

from companion.config import MocapConfig
from companion.daemon.mocap_input import MocapInput, classify
from companion.wire.pose import Pose, encode_pose
from companion.wire.session import open_session

KEY = "vicon/testdrone/pose"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    port = _free_port()
    pub = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    sub = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    try:
        yield pub, sub
    finally:
        sub.close()
        pub.close()


def _pose(seq: int, t_us: int, z_m: float = 1.0) -> Pose:
    return Pose(seq=seq, t_us=t_us, x_m=0.1, y_m=-0.2, z_m=z_m)


def test_mocap_input_classify_reasons() -> None:
    """Each defect of a record maps to its reason."""
    good = encode_pose(_pose(1, 1000))
    assert classify(good)[1] is None
    assert classify(good[:-1])[1] == "size"
    assert classify(b"XPOS" + good[4:])[1] == "magic"
    assert classify(good[:4] + struct.pack("<H", 9) + good[6:])[1] == "version"
    assert classify(encode_pose(_pose(1, 1000, z_m=math.nan)))[1] == "non_finite"
    bad_q = Pose(seq=1, t_us=1, x_m=0, y_m=0, z_m=1, qw=2.0)
    assert classify(encode_pose(bad_q))[1] == "quaternion"
    invalid = Pose(seq=1, t_us=1, x_m=0, y_m=0, z_m=1, flags=0)
    assert classify(encode_pose(invalid))[1] == "not_valid"


async def test_mocap_input_malformed_counted_and_ignored(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    """Good poses arrive as Pose objects; wrong size, bad magic and NaN records are counted
    per reason as malformed, backwards, duplicate and far-future ones as gated; none is
    delivered."""
    pub_session, sub_session = sessions
    cfg = MocapConfig(acquire_frames=1)
    async with MocapInput(session=sub_session, key=KEY, config=cfg) as mocap:
        pub = pub_session.declare_publisher(KEY)
        await asyncio.sleep(0.5)  # let the subscription propagate
        t0 = time.time_ns() // 1000
        pub.put(encode_pose(_pose(1, t0)))
        (first,) = await mocap.wait_poses(timeout_s=2.0)
        assert first.pose.seq == 1
        good = encode_pose(_pose(2, t0 + 10_000))
        for payload in (
            good[:40],  # size
            b"ABCD" + good[4:],  # magic
            encode_pose(_pose(3, t0 + 20_000, z_m=math.nan)),  # NaN
            encode_pose(_pose(4, t0 - 10_000)),  # backwards in time
            encode_pose(_pose(1, t0 + 30_000)),  # duplicate seq
            encode_pose(_pose(6, t0 + 3_600_000_000)),  # an hour ahead
        ):
            pub.put(payload)
        pub.put(encode_pose(_pose(5, t0 + 40_000, z_m=1.05)))
        (nxt,) = await mocap.wait_poses(timeout_s=2.0)
        assert nxt.pose.seq == 5
        assert nxt.pose.z_m == 1.05
        stats = mocap.stats()
        assert stats["accepted"] == 2
        m, g = stats["malformed"], stats["gated"]
        assert (m["size"], m["magic"], m["non_finite"]) == (1, 1, 1)
        assert (g["backwards"], g["duplicate"], g["future"]) == (1, 1, 1)
        assert stats["malformed_total"] == 3
        assert stats["gated_total"] == 3
        assert mocap.age_s() < 1.0
        assert await mocap.wait_poses(timeout_s=0.05) == []
        pub.undeclare()


async def test_mocap_input_backlog_in_order_bounded(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    """Frames that arrive while the consumer is busy are all handed over, oldest first (the
    controller steps each one); beyond max_backlog the oldest are counted superseded."""
    pub_session, sub_session = sessions
    cfg = MocapConfig(acquire_frames=1)
    async with MocapInput(session=sub_session, key=KEY, max_backlog=4, config=cfg) as mocap:
        pub = pub_session.declare_publisher(KEY)
        await asyncio.sleep(0.5)
        t0 = time.time_ns() // 1000
        for seq in (1, 2, 3):
            pub.put(encode_pose(_pose(seq, t0 + seq * 10_000)))
        await asyncio.sleep(0.3)  # the consumer is busy: three frames queue up
        assert [rp.pose.seq for rp in await mocap.wait_poses(timeout_s=1.0)] == [1, 2, 3]
        t1 = time.time_ns() // 1000
        for seq in range(4, 11):  # seven frames into a backlog of four
            pub.put(encode_pose(_pose(seq, t1 + seq * 10_000)))
        await asyncio.sleep(0.3)
        assert [rp.pose.seq for rp in await mocap.wait_poses(timeout_s=1.0)] == [7, 8, 9, 10]
        stats = mocap.stats()
        assert stats["accepted"] == 10
        assert stats["superseded"] == 3
        assert stats["max_backlog"] == 4
        pub.undeclare()
    with pytest.raises(ValueError, match="max_backlog"):
        MocapInput(session=sub_session, key=KEY, max_backlog=0)
