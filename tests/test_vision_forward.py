"""VehicleLink forwards mocap as VISION_POSITION_ESTIMATE the way PX4's EKF2 fuses it.

A pymavlink "autopilot" on UDP loopback (HEARTBEAT as PX4, PARAM_VALUE, TIMESYNC answers and
requests on its own boot clock, like PX4's MavlinkTimesync) decodes what the real MAVSDK
behind :class:`VehicleLink` sends: the covariance of the configured mocap noise and a capture
time moved into the autopilot's clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_process import free_udp_port

from companion.config import CompanionConfig
from companion.daemon.vehicle_link import VehicleLink, pose_covariance
from companion.wire.pose import Pose

_PARAMS: dict[str, tuple[float, int]] = {
    "MPC_THR_HOVER": (0.45, mavlink.MAV_PARAM_TYPE_REAL32),
    "EKF2_EV_CTRL": (11, mavlink.MAV_PARAM_TYPE_INT32),
    "EKF2_HGT_REF": (3, mavlink.MAV_PARAM_TYPE_INT32),
    "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_OBL_RC_ACT": (5, mavlink.MAV_PARAM_TYPE_INT32),
    "PD_GRIPPER_TYPE": (0, mavlink.MAV_PARAM_TYPE_INT32),
    "PD_GRIPPER_TO": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),
}
#: The fake's clock starts far from the Unix epoch, as PX4's boot clock does.
_BOOT_OFFSET_NS = 5_000 * 1_000_000_000


@dataclass
class _Vision:
    msg: Any
    boot_us_rx: int
    unix_us_rx: int


class _FakePx4(threading.Thread):
    """A minimal PX4 on one UDP socket, sending to the daemon's ``udpin`` port."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True, name="fake_px4")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.remote = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.t0_ns = time.monotonic_ns()
        self.visions: list[_Vision] = []
        #: Offsets (ns) of the peer's answers to our TIMESYNC requests: (tc1 − midpoint).
        self.timesync_offsets_ns: list[int] = []
        self.stop = threading.Event()

    def write(self, buf: bytes) -> None:  # pymavlink's MAVLink object writes here
        with contextlib.suppress(OSError):
            self.sock.sendto(buf, self.remote)

    def boot_ns(self) -> int:
        return time.monotonic_ns() - self.t0_ns + _BOOT_OFFSET_NS

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.25
                self.mav.heartbeat_send(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16,
                    mavlink.MAV_STATE_STANDBY,
                )
                self.mav.extended_sys_state_send(0, mavlink.MAV_LANDED_STATE_ON_GROUND)
                self.mav.timesync_send(0, self.boot_ns())
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, OSError):
                continue
            for msg in self.mav.parse_buffer(data) or []:
                self._handle(msg)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer on our clock, as PX4 does
                self.mav.timesync_send(self.boot_ns(), msg.ts1)
            else:  # an answer to ours: how far the peer's clock is from ours
                self.timesync_offsets_ns.append(msg.tc1 - (msg.ts1 + self.boot_ns()) // 2)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.split("\x00", 1)[0]
            if name in _PARAMS:
                value, ptype = _PARAMS[name]
                if ptype == mavlink.MAV_PARAM_TYPE_INT32:  # PX4 sends INT32 byte-wise
                    value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                self.mav.param_value_send(name.encode(), value, ptype, len(_PARAMS),
                                          list(_PARAMS).index(name))
        elif kind == "VISION_POSITION_ESTIMATE":
            self.visions.append(_Vision(msg, self.boot_ns() // 1000, time.time_ns() // 1000))


@contextlib.contextmanager
def _fake_px4(port: int) -> Iterator[_FakePx4]:
    fake = _FakePx4(port)
    fake.start()
    try:
        yield fake
    finally:
        fake.stop.set()
        fake.join(timeout=2.0)
        fake.sock.close()


def _config(port: int, **mocap: Any) -> CompanionConfig:
    return CompanionConfig.model_validate({
        "vehicle": {"mavlink_url": f"udpin://127.0.0.1:{port}", "connect_timeout_s": 10.0},
        "mocap": {"position_noise_m": 0.002, "attitude_noise_rad": 0.01, **mocap},
    })


async def _wait(what: str, cond: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)


async def _forward(link: VehicleLink, fake: _FakePx4, pose: Pose) -> _Vision:
    before = len(fake.visions)
    link.send_vision(pose)
    await _wait("the forwarded pose", lambda: len(fake.visions) > before, 3.0)
    return fake.visions[before]


@pytest.fixture
def port() -> int:
    return free_udp_port()


async def test_vision_forward_carries_covariance_and_autopilot_time(port: int) -> None:
    """The forwarded pose has the noise covariance (PX4's diagonal indices) and its capture
    time in the autopilot's clock: 15 ms before the autopilot received it."""
    with _fake_px4(port) as fake:
        async with VehicleLink(config=_config(port)) as link:
            # MAVSDK answers PX4's TIMESYNC only once its own sync has converged.
            await _wait("MAVSDK's timesync", lambda: len(fake.timesync_offsets_ns) >= 2, 15.0)
            capture_us = time.time_ns() // 1000 - 15_000
            pose = Pose(seq=1, t_us=capture_us, x_m=1.0, y_m=2.0, z_m=3.0)
            got = await _forward(link, fake, pose)
    msg = got.msg
    assert (msg.x, msg.y, msg.z) == pytest.approx((1.0, -2.0, -3.0))  # z up → NED

    # Independent construction: the row-major upper triangle of diag(σ²) (numpy triu).
    full = np.diag([0.002**2] * 3 + [0.01**2] * 3)
    expected = full[np.triu_indices(6)]
    np.testing.assert_allclose(msg.covariance, expected, rtol=1e-6, atol=0.0)  # float32 wire
    assert [msg.covariance[i] for i in (0, 6, 11)] == pytest.approx([4e-6] * 3, rel=1e-6)
    assert [msg.covariance[i] for i in (15, 18, 20)] == pytest.approx([1e-4] * 3, rel=1e-6)
    np.testing.assert_allclose(pose_covariance(0.002, 0.01), expected, rtol=1e-12)

    # The stamp is the capture instant on the autopilot's clock: its age at receipt is the
    # 15 ms before sending plus the loopback transit (tolerance: MAVSDK's timesync keeps
    # samples with RTT < 10 ms, so its offset is within 5 ms).
    age_us = got.boot_us_rx - msg.usec
    assert 10_000 <= age_us <= 25_000, age_us
    # PX4's own timesync would converge on offset ≈ 0: MAVSDK answers on the mapped clock.
    assert abs(fake.timesync_offsets_ns[-1]) < 5_000_000, fake.timesync_offsets_ns


async def test_vision_forward_restamps_an_unsynchronised_capture_time(port: int) -> None:
    """A capture time 10 s off the companion's clock (mocap host not synchronised) is
    replaced by the forwarding time; vision_restamped counts it."""
    with _fake_px4(port) as fake:
        async with VehicleLink(config=_config(port)) as link:
            await _wait("MAVSDK's timesync", lambda: len(fake.timesync_offsets_ns) >= 2, 15.0)
            pose = Pose(seq=1, t_us=time.time_ns() // 1000 - 10_000_000, x_m=0.0, y_m=0.0,
                        z_m=1.0)
            got = await _forward(link, fake, pose)
            assert link.vision_restamped == 1
    assert 0 <= got.boot_us_rx - got.msg.usec <= 10_000


async def test_vision_forward_off_sends_nothing(port: int) -> None:
    """mocap.forward_vision = false: no VISION_POSITION_ESTIMATE leaves the daemon."""
    with _fake_px4(port) as fake:
        async with VehicleLink(config=_config(port, forward_vision=False)) as link:
            link.send_vision(Pose(seq=1, t_us=time.time_ns() // 1000, x_m=0.0, y_m=0.0,
                                  z_m=1.0))
            await asyncio.sleep(0.5)
            assert link.vision_sent == 0
    assert fake.visions == []


async def test_vehicle_link_reads_the_preflight_parameters(port: int) -> None:
    """At connect the link reads the preflight parameters with their MAVLink types; a correct
    PX4 gives no error."""
    with _fake_px4(port) as fake:
        del fake
        async with VehicleLink(config=_config(port)) as link:
            assert link.params == {
                "EKF2_EV_CTRL": 11.0, "EKF2_HGT_REF": 3.0, "COM_OF_LOSS_T": 1.0,
                "COM_OBL_RC_ACT": 5.0, "PD_GRIPPER_TYPE": 0.0, "PD_GRIPPER_TO": 1.0,
            }
            assert link.params_unread == {}
            assert link.hover_thrust == pytest.approx(0.45)
            assert [f.severity.value for f in link.check_connect()] == ["info"]
            # The fake sends no LOCAL_POSITION_NED: no autopilot altitude, offboard refused.
            assert math.isnan(link.autopilot_z_ned_m())
