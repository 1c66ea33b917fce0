"""Mocap pose wire format shared by the SITL, a real VICON bridge and the daemon.

Schema ``companion.wire.pose`` version 1: a fixed 80-byte little-endian record, published on
zenoh key ``vicon/<subject>/pose``.

==========  ======  ==========================================================
field       type    meaning
==========  ======  ==========================================================
magic       4s      ``b"CPOS"``
version     u16     ``1``
flags       u16     bit 0: pose valid (tracking not lost)
seq         u32     publisher's frame counter, wraps at 2**32
t_us        i64     capture time, microseconds since the Unix epoch
                    (``time.time_ns() // 1000`` on the capturing host)
x_m..z_m    3×f64   position in the mocap world frame, metres; z is up
qw..qz      4×f64   attitude quaternion, body to world (scalar first)
==========  ======  ==========================================================

The world frame is the VICON convention (x forward, y left, z up). The daemon converts to
NED only at the MAVLink boundary.

>>> p = Pose(seq=7, t_us=1_000_000, x_m=0.1, y_m=-0.2, z_m=1.0)
>>> decode_pose(encode_pose(p)) == p
True
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = [
    "POSE_FLAG_VALID",
    "POSE_MAGIC",
    "POSE_RECORD_SIZE_B",
    "POSE_SCHEMA_VERSION",
    "MalformedPoseError",
    "Pose",
    "decode_pose",
    "encode_pose",
]

POSE_MAGIC = b"CPOS"
POSE_SCHEMA_VERSION = 1
POSE_FLAG_VALID = 0x1
_STRUCT = struct.Struct("<4sHHIq7d")
POSE_RECORD_SIZE_B = _STRUCT.size


class MalformedPoseError(ValueError):
    """A received pose record cannot be used; the message says why."""


@dataclass(frozen=True, slots=True)
class Pose:
    """One mocap sample. Positions in metres (z up), quaternion scalar-first."""

    seq: int
    t_us: int
    x_m: float
    y_m: float
    z_m: float
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    flags: int = POSE_FLAG_VALID

    def to_log(self) -> dict[str, float | int]:
        """The fields of the flight log's ``/pose`` message but ``t_s`` (the logging host's
        time, which the writer adds): ``seq``, position (m) and quaternion."""
        return {
            "seq": self.seq,
            "x_m": self.x_m,
            "y_m": self.y_m,
            "z_m": self.z_m,
            "qw": self.qw,
            "qx": self.qx,
            "qy": self.qy,
            "qz": self.qz,
        }


def encode_pose(pose: Pose) -> bytes:
    """Serialise ``pose`` to the version-1 wire record."""
    return _STRUCT.pack(
        POSE_MAGIC,
        POSE_SCHEMA_VERSION,
        pose.flags,
        pose.seq & 0xFFFFFFFF,
        pose.t_us,
        pose.x_m,
        pose.y_m,
        pose.z_m,
        pose.qw,
        pose.qx,
        pose.qy,
        pose.qz,
    )


def decode_pose(payload: bytes | bytearray | memoryview) -> Pose:
    """Parse and validate one record; raise :class:`MalformedPoseError` on any defect."""
    if len(payload) != POSE_RECORD_SIZE_B:
        raise MalformedPoseError(
            f"pose record is {len(payload)} bytes, expected {POSE_RECORD_SIZE_B}"
        )
    magic, version, flags, seq, t_us, x, y, z, qw, qx, qy, qz = _STRUCT.unpack(payload)
    if magic != POSE_MAGIC:
        raise MalformedPoseError(f"bad magic {magic!r}")
    if version != POSE_SCHEMA_VERSION:
        raise MalformedPoseError(f"unsupported pose schema version {version}")
    values = (x, y, z, qw, qx, qy, qz)
    if not all(math.isfinite(v) for v in values):
        raise MalformedPoseError("pose contains a non-finite value")
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if abs(norm - 1.0) > 1e-3:
        raise MalformedPoseError(f"quaternion norm {norm:.6f} is not 1")
    return Pose(seq=seq, t_us=t_us, x_m=x, y_m=y, z_m=z, qw=qw, qx=qx, qy=qy, qz=qz, flags=flags)
