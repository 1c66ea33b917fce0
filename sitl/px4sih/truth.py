"""SIH ground truth from HIL_STATE_QUATERNION, in the mocap world frame.

PX4 fills HIL_STATE_QUATERNION from SIH's ground-truth topics: latitude and longitude in
degE7, altitude in mm, NED velocity in cm/s, the body (FRD) to NED attitude quaternion. It
leaves ``time_usec`` at 0, so a sample is stamped with its arrival time on this host.

Position is the azimuthal-equidistant projection about SIH's origin (``SIH_LOC_LAT0``,
``SIH_LOC_LON0``, ``SIH_LOC_H0``, single-precision parameters, read back from PX4 so that
the origin is the very one SIH projects about): the same local frame as SIH's own local
position, so the vehicle starts at (0, 0, 0). The degE7 integers quantise north to 1.11 cm
and east to 1.11·cos(lat) cm; altitude to 1 mm.

The mocap world frame is x forward (north), y left (west), z up; the body frame FLU. A
rotation by π about x maps NED to it and FRD to FLU, so ``(w, x, y, z) → (w, x, −y, −z)``.

>>> ref = GeoReference(lat_deg=47.397742, lon_deg=8.545594, alt_m=489.4)
>>> n, e = ref.project(47.397742 + 1e-5, 8.545594)
>>> round(n, 3), round(e, 6)
(1.112, 0.0)
>>> q = frd_ned_to_flu_world(1.0, 0.0, 0.0, 0.0)
>>> q == (1.0, 0.0, -0.0, -0.0)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["EARTH_RADIUS_M", "GeoReference", "TruthSample", "frd_ned_to_flu_world"]

#: Earth radius of PX4's map projection (``CONSTANTS_RADIUS_OF_EARTH``), m.
EARTH_RADIUS_M = 6_371_000.0


def frd_ned_to_flu_world(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float, float]:
    """Body-FRD→NED quaternion (scalar first) to body-FLU→world (x fwd, y left, z up)."""
    return w, x, -y, -z


@dataclass(frozen=True, slots=True)
class GeoReference:
    """The local frame's origin: latitude, longitude (deg), altitude (m AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def project(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) in metres of a point, azimuthal equidistant about the origin."""
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        cos_dlon = math.cos(lon - lon0)
        arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_dlon
        c = math.acos(max(-1.0, min(1.0, arg)))
        k = c / math.sin(c) if c > 1e-12 else 1.0
        north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_dlon)
        east = k * math.cos(lat) * math.sin(lon - lon0)
        return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


@dataclass(frozen=True, slots=True)
class TruthSample:
    """One ground-truth sample in the mocap world frame (m, m/s; z up), quaternion FLU→world.

    ``t_us``: arrival time, µs since the Unix epoch; ``t_mono_s``: arrival, ``time.monotonic``.
    """

    t_us: int
    t_mono_s: float
    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    qw: float
    qx: float
    qy: float
    qz: float

    @classmethod
    def from_hil_state(
        cls, msg: Any, ref: GeoReference, *, t_us: int, t_mono_s: float
    ) -> TruthSample:
        """From a pymavlink HIL_STATE_QUATERNION message."""
        north, east = ref.project(msg.lat * 1e-7, msg.lon * 1e-7)
        up = msg.alt * 1e-3 - ref.alt_m
        qw, qx, qy, qz = (float(v) for v in msg.attitude_quaternion)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) or 1.0
        qw, qx, qy, qz = frd_ned_to_flu_world(qw / norm, qx / norm, qy / norm, qz / norm)
        return cls(
            t_us=t_us,
            t_mono_s=t_mono_s,
            x_m=north,
            y_m=-east,
            z_m=up,
            vx_m_s=msg.vx * 1e-2,
            vy_m_s=-msg.vy * 1e-2,
            vz_m_s=-msg.vz * 1e-2,
            qw=qw,
            qx=qx,
            qy=qy,
            qz=qz,
        )

    def to_json(self) -> dict[str, float | int]:
        return {
            "t_us": self.t_us,
            "x_m": round(self.x_m, 5),
            "y_m": round(self.y_m, 5),
            "z_m": round(self.z_m, 5),
            "vx_m_s": round(self.vx_m_s, 3),
            "vy_m_s": round(self.vy_m_s, 3),
            "vz_m_s": round(self.vz_m_s, 3),
            "qw": round(self.qw, 6),
            "qx": round(self.qx, 6),
            "qy": round(self.qy, 6),
            "qz": round(self.qz, 6),
        }
