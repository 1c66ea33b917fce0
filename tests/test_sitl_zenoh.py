"""zenoh side of ``python -m sitl``: mocap poses, the state queryable and fault injection."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from pymavlink import mavutil
from sitl_process import SitlHandle, query_json, running_sitl, sitl_zenoh_session

from companion.wire.pose import MalformedPoseError, Pose, decode_pose

mavlink = mavutil.mavlink


class _PoseRecorder:
    """Collects (arrival monotonic s, Pose | None for malformed) from the pose key."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[float, Pose | None]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            pose: Pose | None = decode_pose(sample.payload.to_bytes())
        except MalformedPoseError:
            pose = None
        with self.lock:
            self.samples.append((time.monotonic(), pose))

    def since(self, t0: float) -> list[tuple[float, Pose | None]]:
        with self.lock:
            return [s for s in self.samples if s[0] >= t0]


@pytest.fixture(scope="module")
def sitl() -> Iterator[SitlHandle]:
    """One SITL for the module (faults are time-limited and cleared between tests)."""
    with running_sitl(autopilot="px4") as handle:
        yield handle


@pytest.fixture(scope="module")
def session(sitl: SitlHandle) -> Iterator[Any]:
    """A zenoh client session connected to the SITL."""
    with sitl_zenoh_session(sitl) as s:
        yield s


@pytest.fixture(scope="module")
def poses(session: Any, sitl: SitlHandle) -> Iterator[_PoseRecorder]:
    """Every pose published while the module runs."""
    recorder = _PoseRecorder()
    subscriber = session.declare_subscriber(sitl.pose_key, recorder)
    time.sleep(0.5)
    yield recorder
    subscriber.undeclare()


@pytest.fixture(autouse=True)
def _clear_faults(session: Any, sitl: SitlHandle) -> Iterator[None]:
    yield
    query_json(session, sitl.fault_key, {"fault": "clear"})


def test_sitl_zenoh_pose_rate_and_schema(poses: _PoseRecorder) -> None:
    """Poses arrive at ~100 Hz, decode as companion.wire.pose v1, seq increases, t_us is now."""
    t0 = time.monotonic()
    time.sleep(2.0)
    got = poses.since(t0)
    decoded = [p for _, p in got if p is not None]
    assert len(decoded) == len(got)
    rate_hz = len(decoded) / 2.0
    assert 90.0 <= rate_hz <= 110.0
    seqs = [p.seq for p in decoded]
    assert all(b > a for a, b in itertools.pairwise(seqs))
    # A starved SITL drops the lag of its real-time loop (sitl.realtime), and with it frames:
    # the frame counter then jumps, as a real VICON's does. Nearly all must be consecutive.
    skipped = seqs[-1] - seqs[0] + 1 - len(seqs)
    assert skipped <= 0.05 * len(seqs), skipped
    assert abs(decoded[-1].t_us / 1e6 - time.time()) < 0.2
    assert abs(decoded[-1].z_m) < 0.01  # on the ground, z up


def test_sitl_zenoh_state_query(session: Any, sitl: SitlHandle) -> None:
    """``sitl/<subject>/state`` replies the truth state as JSON."""
    state = query_json(session, sitl.state_key)
    assert state["flight_mode"] == "hold"
    assert state["armed"] is False
    assert len(state["position_ned_m"]) == 3
    assert state["sim_time_s"] > 0.0
    assert state["active_faults"] == {}


def test_sitl_zenoh_mocap_dropout(session: Any, sitl: SitlHandle, poses: _PoseRecorder) -> None:
    """A mocap_dropout fault stops the poses for its duration; they then resume."""
    reply = query_json(session, sitl.fault_key, {"fault": "mocap_dropout", "duration_s": 1.0})
    assert reply["accepted"] is True
    assert reply["active"] == {"mocap_dropout": pytest.approx(1.0, abs=0.05)}
    t0 = time.monotonic()
    time.sleep(2.0)
    arrivals = [t for t, _ in poses.since(t0)]
    gaps = [b - a for a, b in zip([t0, *arrivals], arrivals, strict=False)]
    assert max(gaps) > 0.85
    assert arrivals
    assert arrivals[-1] > t0 + 1.5


def test_sitl_zenoh_bad_fault_request(session: Any, sitl: SitlHandle) -> None:
    """Unknown faults and out-of-range fields are refused with a reason."""
    for request in ({"fault": "warp"}, {"fault": "mavlink_loss", "fraction": 2.0,
                                        "duration_s": 1}, b"not json"):
        reply = query_json(session, sitl.fault_key, request)
        assert reply["accepted"] is False
        assert reply["error"]


def test_sitl_zenoh_malformed_pose_flood(session: Any, sitl: SitlHandle,
                                         poses: _PoseRecorder) -> None:
    """malformed_poses publishes garbage at the requested rate beside the real poses."""
    t0 = time.monotonic()
    reply = query_json(session, sitl.fault_key,
                       {"fault": "malformed_poses", "duration_s": 1.0, "rate_hz": 1000})
    assert reply["accepted"] is True
    time.sleep(1.5)
    got = poses.since(t0)
    bad = sum(1 for _, p in got if p is None)
    good = sum(1 for _, p in got if p is not None)
    assert 700 <= bad <= 1100
    assert good >= 120


def _heartbeats(conn: Any, duration_s: float) -> list[float]:
    times: list[float] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        if msg is not None:
            times.append(time.monotonic())
    return times


def test_sitl_zenoh_link_cut_and_latency(session: Any, sitl: SitlHandle) -> None:
    """link_cut silences MAVLink for its duration; mavlink_latency delays replies both ways."""
    conn = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=246)
    try:
        assert conn.wait_heartbeat(timeout=5) is not None
        reply = query_json(session, sitl.fault_key, {"fault": "link_cut", "duration_s": 2.5})
        assert reply["accepted"] is True
        t0 = time.monotonic()
        assert _heartbeats(conn, 2.2) == []
        assert conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0) is not None
        assert time.monotonic() - t0 > 2.3

        reply = query_json(session, sitl.fault_key,
                           {"fault": "mavlink_latency", "latency_s": 0.3, "duration_s": 5})
        assert reply["accepted"] is True
        time.sleep(0.4)  # packets already queued before the fault drain first
        t0 = time.monotonic()
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                   mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3.0)
        assert ack is not None
        assert time.monotonic() - t0 >= 0.55  # 0.3 s in + 0.3 s out
    finally:
        conn.close()


def test_sitl_zenoh_mavlink_loss(session: Any, sitl: SitlHandle) -> None:
    """mavlink_loss drops about the requested fraction of the outgoing stream."""
    conn = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=247)
    try:
        assert conn.wait_heartbeat(timeout=5) is not None

        def count_positions(duration_s: float) -> int:
            n, end = 0, time.monotonic() + duration_s
            while time.monotonic() < end:
                if conn.recv_match(type="LOCAL_POSITION_NED", blocking=True,
                                   timeout=0.1) is not None:
                    n += 1
            return n

        baseline = count_positions(1.0)
        reply = query_json(session, sitl.fault_key,
                           {"fault": "mavlink_loss", "fraction": 0.5, "duration_s": 3})
        assert reply["accepted"] is True
        lossy = count_positions(2.0) / 2.0
        assert 0.3 * baseline < lossy < 0.7 * baseline
    finally:
        conn.close()
