"""pymavlink (mavutil) client against ``python -m sitl`` in another process."""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from sitl_process import SitlHandle, running_sitl

mavlink = mavutil.mavlink


@pytest.fixture(scope="module")
def sitl() -> Iterator[SitlHandle]:
    """One PX4-flavour SITL shared by this module's tests."""
    with running_sitl(autopilot="px4", sysid=7) as handle:
        yield handle


@pytest.fixture
def link(sitl: SitlHandle) -> Iterator[Any]:
    """A mavutil connection on the SITL's API link, after the first heartbeat."""
    conn = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=245,
                                      source_component=190)
    try:
        hb = conn.wait_heartbeat(timeout=5)
        assert hb is not None, "no heartbeat from the SITL"
        yield conn
    finally:
        conn.close()


def _recv(conn: Any, kind: str, timeout_s: float = 3.0, **match: Any) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and all(getattr(msg, k) == v for k, v in match.items()):
            return msg
    return None


def _command(conn: Any, command: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(7, 1, command, 0, *p)
    return _recv(conn, "COMMAND_ACK", command=command)


def test_sitl_mavlink_heartbeat(sitl: SitlHandle, link: Any) -> None:
    """HEARTBEAT at 1 Hz from component 1 of the configured system, PX4 quadrotor."""
    first = _recv(link, "HEARTBEAT")
    t0 = time.monotonic()
    second = _recv(link, "HEARTBEAT")
    period_s = time.monotonic() - t0
    for hb in (first, second):
        assert hb.get_srcSystem() == 7
        assert hb.get_srcComponent() == 1
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert hb.type == mavlink.MAV_TYPE_QUADROTOR
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert 0.7 < period_s < 1.3
    assert sitl.ready_line.startswith("SITL ready")


def test_sitl_mavlink_param_list_read_set(link: Any) -> None:
    """PARAM_REQUEST_LIST returns every parameter once; READ and SET answer PARAM_VALUE."""
    link.mav.param_request_list_send(7, 1)
    seen: dict[int, Any] = {}
    count = None
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None:
            count = msg.param_count
            seen[msg.param_index] = msg
    assert count is not None
    assert count > 10
    assert len(seen) == count
    names = {m.param_id for m in seen.values()}
    assert {"MPC_Z_P", "MPC_THR_HOVER", "MIS_TAKEOFF_ALT"} <= names

    link.mav.param_request_read_send(7, 1, b"MPC_Z_VEL_P_ACC", -1)
    msg = _recv(link, "PARAM_VALUE", param_id="MPC_Z_VEL_P_ACC")
    assert msg is not None
    assert msg.param_value == pytest.approx(4.0)

    link.mav.param_set_send(7, 1, b"MPC_Z_P", 0.8, mavlink.MAV_PARAM_TYPE_REAL32)
    msg = _recv(link, "PARAM_VALUE", param_id="MPC_Z_P")
    assert msg is not None
    assert msg.param_value == pytest.approx(0.8)

    # PX4 encodes INT32 parameters byte-wise: the float field carries the integer's bits.
    as_float = struct.unpack("<f", struct.pack("<i", 1))[0]
    link.mav.param_set_send(7, 1, b"MPC_USE_HTE", as_float, mavlink.MAV_PARAM_TYPE_INT32)
    msg = _recv(link, "PARAM_VALUE", param_id="MPC_USE_HTE")
    assert msg is not None
    assert msg.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == 1
    link.mav.param_set_send(7, 1, b"MPC_USE_HTE", 0.0, mavlink.MAV_PARAM_TYPE_INT32)
    assert _recv(link, "PARAM_VALUE", param_id="MPC_USE_HTE") is not None


def test_sitl_mavlink_unsupported_command(link: Any) -> None:
    """A command the vehicle does not know is acked MAV_RESULT_UNSUPPORTED (LONG and INT)."""
    ack = _command(link, mavlink.MAV_CMD_DO_SET_ROI_LOCATION, 1.0)
    assert ack is not None
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert ack.target_system == 245
    assert ack.target_component == 190
    link.mav.command_int_send(7, 1, 0, 31010, 0, 0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)
    ack = _recv(link, "COMMAND_ACK", command=31010)
    assert ack is not None
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_sitl_mavlink_malformed_command(sitl: SitlHandle, link: Any) -> None:
    """NaN where a number is needed is refused (not accepted), garbage is ignored; still alive."""
    ack = _command(link, mavlink.MAV_CMD_DO_SET_MODE, math.nan, math.nan)
    assert ack is not None
    assert ack.result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED,
                          mavlink.MAV_RESULT_UNSUPPORTED)
    ack = _command(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)
    assert ack is not None
    assert ack.result != mavlink.MAV_RESULT_ACCEPTED
    ack = _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, 1e5)
    assert ack is not None
    assert ack.result != mavlink.MAV_RESULT_ACCEPTED
    # Raw garbage and a truncated MAVLink 2 frame straight at the vehicle's socket.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        vehicle_addr = ("127.0.0.1", _vehicle_port(link))
        raw.sendto(b"\xfd\x09\x00\x00\x00\x07\x01\x4c", vehicle_addr)
        raw.sendto(os.urandom(300), vehicle_addr)
    assert _recv(link, "HEARTBEAT") is not None
    assert sitl.alive()
    hb = _command(link, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT)
    assert hb is not None
    assert hb.result == mavlink.MAV_RESULT_ACCEPTED


def test_sitl_mavlink_request_message_and_interval(link: Any) -> None:
    """REQUEST_MESSAGE gives AUTOPILOT_VERSION; SET_MESSAGE_INTERVAL changes a stream's rate."""
    ack = _command(link, mavlink.MAV_CMD_REQUEST_MESSAGE,
                   mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, *([math.nan] * 6))
    assert ack is not None
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = _recv(link, "AUTOPILOT_VERSION")
    assert version is not None
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2

    ack = _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                   mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)  # 10 Hz
    assert ack is not None
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _recv(link, "LOCAL_POSITION_NED")
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 2.0:
        if link.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.2) is not None:
            n += 1
    assert 15 <= n <= 25
    ack = _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                   mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)  # back to default
    assert ack is not None
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def test_sitl_mavlink_telemetry_streams(link: Any) -> None:
    """The streams MAVSDK needs arrive: SYS_STATUS health, landed state, position, home."""
    status = _recv(link, "SYS_STATUS")
    assert status is not None
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_GPS, mavlink.MAV_SYS_STATUS_PREARM_CHECK):
        assert status.onboard_control_sensors_health & bit
    ext = _recv(link, "EXTENDED_SYS_STATE")
    assert ext is not None
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    pos = _recv(link, "LOCAL_POSITION_NED")
    assert pos is not None
    assert abs(pos.z) < 0.05
    assert _recv(link, "ATTITUDE_QUATERNION") is not None
    assert _recv(link, "HOME_POSITION", timeout_s=3.0) is not None


def _vehicle_port(conn: Any) -> int:
    """The SITL's local port, as learnt by the udpin connection from its packets."""
    (addr,) = tuple(conn.clients)
    return int(addr[1])


def test_sitl_mavlink_vision_pose_counted(sitl: SitlHandle, link: Any) -> None:
    """VISION_POSITION_ESTIMATE and ODOMETRY reach the vehicle; the events file counts them."""
    nan21 = [math.nan] * 21
    for i in range(20):
        link.mav.vision_position_estimate_send(i * 10_000, 0.0, 0.0, -0.01, 0.0, 0.0, 0.0)
    for i in range(5):
        link.mav.odometry_send(i * 10_000, mavlink.MAV_FRAME_LOCAL_NED,
                               mavlink.MAV_FRAME_BODY_FRD, 0.0, 0.0, -0.01, [1.0, 0.0, 0.0, 0.0],
                               math.nan, math.nan, math.nan, math.nan, math.nan, math.nan,
                               nan21, nan21)
    deadline = time.monotonic() + 3.0
    counts: dict[str, Any] = {}
    while time.monotonic() < deadline:
        found = [e for e in sitl.read_events() if e["kind"] == "counts"]
        counts = found[-1] if found else {}
        if counts.get("vision_position_estimate") == 20 and counts.get("odometry") == 5:
            break
        time.sleep(0.2)
    assert counts.get("vision_position_estimate") == 20
    assert counts.get("odometry") == 5
    assert any(e["kind"] == "vision_started" for e in sitl.read_events())
