"""Attitude and frame conversions: the one quaternion ↔ Euler and mocap ↔ NED implementation.

Conventions:

- Quaternions are scalar first, ``(w, x, y, z)``, and rotate body vectors into the world frame.
- Euler angles are ZYX (yaw about z, then pitch about the new y, then roll about the new x),
  in radians, as MAVLink's ATTITUDE and PX4/ArduPilot use them: roll and yaw in [-π, π],
  pitch in [-π/2, π/2].
- The mocap world frame is the VICON one (x forward, y left, z up) with an FLU body frame; the
  autopilot's is NED with an FRD body frame. A rotation by π about x maps one onto the other
  in both the world and the body, so x stays and y, z flip sign; roll stays and pitch, yaw flip
  sign.

>>> q = quat_from_euler(0.1, -0.2, 0.3)
>>> [round(a, 12) for a in euler_from_quat(*q)]
[0.1, -0.2, 0.3]
>>> n, e, d, roll, pitch, yaw = mocap_to_ned(1.0, 2.0, 3.0, *quat_from_euler(0.1, 0.2, 0.3))
>>> (n, e, d), [round(a, 12) for a in (roll, pitch, yaw)]
((1.0, -2.0, -3.0), [0.1, -0.2, -0.3])
"""

from __future__ import annotations

import math

from companion.wire.pose import Pose

__all__ = [
    "Euler",
    "Quaternion",
    "euler_from_quat",
    "mocap_to_ned",
    "ned_to_mocap",
    "pose_to_ned",
    "quat_from_euler",
]

#: ``(w, x, y, z)``, scalar first.
Quaternion = tuple[float, float, float, float]
#: ``(roll, pitch, yaw)``, ZYX, radians.
Euler = tuple[float, float, float]


def euler_from_quat(w: float, x: float, y: float, z: float) -> Euler:
    """ZYX Euler angles (roll, pitch, yaw), rad, of a unit quaternion (scalar first).

    The quaternion is not normalised here (callers that accept any norm divide first). The
    pitch argument of ``asin`` is clamped to [-1, 1], so rounding at ±90° cannot raise; a NaN
    component gives NaN roll and yaw, and the clamp turns the NaN pitch argument into +π/2.
    """
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quaternion:
    """Unit quaternion ``(w, x, y, z)`` of the ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll_rad * 0.5), math.sin(roll_rad * 0.5)
    cp, sp = math.cos(pitch_rad * 0.5), math.sin(pitch_rad * 0.5)
    cy, sy = math.cos(yaw_rad * 0.5), math.sin(yaw_rad * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def mocap_to_ned(
    x_m: float, y_m: float, z_m: float, qw: float, qx: float, qy: float, qz: float
) -> tuple[float, float, float, float, float, float]:
    """Mocap position (m, z up) and FLU attitude → ``(north_m, east_m, down_m, roll, pitch,
    yaw)``, the NED position and the FRD Euler angles (rad)."""
    roll, pitch, yaw = euler_from_quat(qw, qx, qy, qz)
    return x_m, -y_m, -z_m, roll, -pitch, -yaw


def ned_to_mocap(
    north_m: float, east_m: float, down_m: float, roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float, float, float, float]:
    """NED position (m) and FRD Euler angles (rad) → ``(x_m, y_m, z_m, qw, qx, qy, qz)``, the
    mocap position (z up) and FLU attitude quaternion; the inverse of :func:`mocap_to_ned`."""
    qw, qx, qy, qz = quat_from_euler(roll_rad, -pitch_rad, -yaw_rad)
    return north_m, -east_m, -down_m, qw, qx, qy, qz


def pose_to_ned(pose: Pose) -> tuple[float, float, float, float, float, float]:
    """:func:`mocap_to_ned` of a mocap :class:`~companion.wire.pose.Pose`."""
    return mocap_to_ned(pose.x_m, pose.y_m, pose.z_m, pose.qw, pose.qx, pose.qy, pose.qz)
