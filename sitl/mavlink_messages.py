"""Outgoing MAVLink messages of the SITL built from a :class:`sitl.vehicle.VehicleState`.

Kept apart from :mod:`sitl.mavlink_endpoint` (which does the I/O) so each stays small. The
global position is a flat-earth projection of the local NED position around a fixed home
(PX4 SITL's default home near Zurich), good to millimetres over a lab-sized flight volume.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.vehicle import VehicleState

__all__ = ["HOME_ALT_M", "HOME_LAT_DEG", "HOME_LON_DEG", "TelemetryBuilder"]

HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_M = 488.0
_EARTH_RADIUS_M = 6_378_137.0

# Sensors reported present, enabled and healthy. MAVSDK's health: gyro/accel/mag bits give the
# calibration flags, GPS gives local *and* global position ok, PRE-ARM-CHECK gives is_armable.
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# flight_sw_version: major << 24 | minor << 16 | patch << 8 | type (255 = release).
_PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255
_ARDUPILOT_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255


def _ms(state: VehicleState) -> int:
    return int(state.time_s * 1000.0) & 0xFFFFFFFF


class TelemetryBuilder:
    """Build the SITL's outgoing messages; :meth:`build` returns ``None`` for unknown ids."""

    def __init__(self, *, autopilot: str) -> None:
        self._autopilot = autopilot
        self._boot_ns = time.monotonic_ns()
        encode = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        if autopilot == "ardupilot":
            encode = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        self._capabilities = _CAPABILITIES | encode
        self._builders: dict[int, Callable[[Any, VehicleState], Any]] = {
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
        }

    def can_build(self, msg_id: int) -> bool:
        """Whether :meth:`build` (or the heartbeat) knows ``msg_id``."""
        return msg_id in self._builders or msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT

    def build(self, mav: Any, msg_id: int, state: VehicleState) -> Any:
        """The message ``msg_id`` for ``state`` (encoded with ``mav``), or ``None``."""
        builder = self._builders.get(msg_id)
        return builder(mav, state) if builder is not None else None

    def heartbeat(self, mav: Any, fields: tuple[int, int, int, int, int]) -> Any:
        """HEARTBEAT from ``SimVehicle.heartbeat_fields()`` (type, autopilot, modes, status)."""
        mav_type, autopilot, base_mode, custom_mode, system_status = fields
        return mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status)

    def _sys_status(self, mav: Any, state: VehicleState) -> Any:
        voltage_mv = min(int(state.battery_voltage_v * 1000.0), 65534)
        return mav.sys_status_encode(
            _SENSORS, _SENSORS, _SENSORS, 150, voltage_mv, -1, 100, 0, 0, 0, 0, 0, 0
        )

    def _extended_sys_state(self, mav: Any, state: VehicleState) -> Any:
        return mav.extended_sys_state_encode(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(state.landed_state)
        )

    def _local_position_ned(self, mav: Any, state: VehicleState) -> Any:
        return mav.local_position_ned_encode(
            _ms(state), *state.position_ned_m, *state.velocity_ned_m_s
        )

    def _attitude_quaternion(self, mav: Any, state: VehicleState) -> Any:
        qw, qx, qy, qz = state.q_wxyz
        return mav.attitude_quaternion_encode(_ms(state), qw, qx, qy, qz, 0.0, 0.0, 0.0)

    def _attitude(self, mav: Any, state: VehicleState) -> Any:
        return mav.attitude_encode(
            _ms(state), state.roll_rad, state.pitch_rad, state.yaw_rad, 0.0, 0.0, 0.0
        )

    def _attitude_target(self, mav: Any, state: VehicleState) -> Any:
        # PX4 streams the attitude setpoint with the collective thrust it is commanding (the
        # plant's thrust command here), which lets an offboard client enter bumplessly.
        # Body rates unknown: type_mask ignores them (bits 0..2).
        return mav.attitude_target_encode(
            _ms(state), 0b0000_0111, list(state.q_wxyz), 0.0, 0.0, 0.0, float(state.thrust_norm)
        )

    def _global_position_int(self, mav: Any, state: VehicleState) -> Any:
        north_m, east_m, down_m = state.position_ned_m
        vn, ve, vd = state.velocity_ned_m_s
        lat_deg, lon_deg = _project(north_m, east_m)
        heading_cdeg = int(math.degrees(state.yaw_rad) % 360.0 * 100.0)
        return mav.global_position_int_encode(
            _ms(state),
            int(lat_deg * 1e7),
            int(lon_deg * 1e7),
            int((HOME_ALT_M - down_m) * 1000.0),
            int(-down_m * 1000.0),
            int(vn * 100.0),
            int(ve * 100.0),
            int(vd * 100.0),
            heading_cdeg,
        )

    def _home_position(self, mav: Any, state: VehicleState) -> Any:
        return mav.home_position_encode(
            int(HOME_LAT_DEG * 1e7),
            int(HOME_LON_DEG * 1e7),
            int(HOME_ALT_M * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            (time.monotonic_ns() - self._boot_ns) // 1000,
        )

    def _autopilot_version(self, mav: Any, state: VehicleState) -> Any:
        version = _ARDUPILOT_VERSION if self._autopilot == "ardupilot" else _PX4_VERSION
        return mav.autopilot_version_encode(
            self._capabilities,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x5117,
        )


def _project(north_m: float, east_m: float) -> tuple[float, float]:
    lat_deg = HOME_LAT_DEG + math.degrees(north_m / _EARTH_RADIUS_M)
    lon_deg = HOME_LON_DEG + math.degrees(
        east_m / (_EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG)))
    )
    return lat_deg, lon_deg
