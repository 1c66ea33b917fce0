"""PX4 v1.16 multicopter position controller (``PositionControl.cpp``), in plain floats.

Cascade, NED frame, per axis with PX4's NaN semantics (a NaN setpoint component means "not
controlled at this level"):

1. ``vel_sp = vel_ff + P_pos·(pos_sp − pos)``; xy limited to ``vel_max_xy`` (position part
   first), z limited to ``[−vel_max_up, vel_max_dn]``.
2. ``acc_sp = acc_ff + P_vel·(vel_sp − vel) + I − D_vel·vel_dot`` (gains in m/s² per m/s).
3. ``body_z = normalise(−acc_x, −acc_y, g − acc_z)``, tilt limited; the collective thrust is
   ``thr_z = acc_z·(hover/g) − hover`` projected on ``body_z``, limited by
   ``[thr_min, thr_max]`` with the horizontal margin ``thr_xy_margin``.
4. Vertical anti-windup by saturation, horizontal tracking anti-windup (Rundqwist), vertical
   integral limited to g.

Output: attitude setpoint (roll, pitch, yaw in rad) and normalised collective thrust.

>>> pc = PositionController(PositionGains.px4_default())
>>> out = pc.update(pos=(0.0, 0.0, -1.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0),
...                 pos_sp=(0.0, 0.0, -1.0), vel_ff=(NAN, NAN, NAN), acc_ff=(NAN, NAN, NAN),
...                 yaw_sp=0.0, hover_thrust=0.5, dt_s=0.01)
>>> round(out.thrust_norm, 6), abs(out.roll_rad) < 1e-12, abs(out.pitch_rad) < 1e-12
(0.5, True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.config import GRAVITY_M_S2

__all__ = ["NAN", "AttitudeThrust", "PositionController", "PositionGains", "Vec3"]

NAN = math.nan
Vec3 = tuple[float, float, float]
_FINITE = math.isfinite


@dataclass(slots=True)
class PositionGains:
    """Gains (1/s, (m/s²)/(m/s), (m/s²)/m) and limits (m/s, normalised thrust, rad)."""

    pos_p_xy: float
    pos_p_z: float
    vel_p_xy: float
    vel_i_xy: float
    vel_d_xy: float
    vel_p_z: float
    vel_i_z: float
    vel_d_z: float
    thr_min: float = 0.12
    thr_max: float = 1.0
    thr_xy_margin: float = 0.3
    tilt_max_rad: float = math.radians(45.0)
    vel_max_xy: float = 12.0
    vel_max_up: float = 3.0
    vel_max_dn: float = 1.5

    @classmethod
    def px4_default(cls) -> PositionGains:
        """PX4 v1.16 defaults (mavlink-facts.md)."""
        return cls(0.95, 1.0, 1.8, 0.4, 0.2, 4.0, 2.0, 0.0)


@dataclass(slots=True)
class AttitudeThrust:
    """Controller output: attitude setpoint (rad) and collective thrust (0..1)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_norm: float
    thrust_ned: Vec3


def _nan_to_zero(v: float) -> float:
    return v if _FINITE(v) else 0.0


def _add_if_not_nan(sp: float, add: float) -> float:
    if _FINITE(sp) and _FINITE(add):
        return sp + add
    if not _FINITE(sp):
        return add
    return sp


def attitude_from_thrust(thr_x: float, thr_y: float, thr_z: float,
                         yaw_sp: float) -> tuple[float, float, float]:
    """PX4 ``ControlMath::bodyzToAttitude``: roll, pitch, yaw (rad) putting body z on −thr."""
    n = math.sqrt(thr_x * thr_x + thr_y * thr_y + thr_z * thr_z)
    if n < 1e-9:
        bzx, bzy, bzz = 0.0, 0.0, 1.0
    else:
        bzx, bzy, bzz = -thr_x / n, -thr_y / n, -thr_z / n
    yc_x, yc_y = -math.sin(yaw_sp), math.cos(yaw_sp)
    # body_x = y_C × body_z
    bxx = yc_y * bzz
    bxy = -yc_x * bzz
    bxz = yc_x * bzy - yc_y * bzx
    if bzz < 0.0:
        bxx, bxy, bxz = -bxx, -bxy, -bxz
    if abs(bzz) < 1e-6:
        bxx, bxy, bxz = 0.0, 0.0, 1.0
    nx = math.sqrt(bxx * bxx + bxy * bxy + bxz * bxz)
    bxx, bxy, bxz = bxx / nx, bxy / nx, bxz / nx
    # body_y = body_z × body_x
    byz = bzx * bxy - bzy * bxx
    # R = [body_x body_y body_z] (columns); ZYX Euler from R
    roll = math.atan2(byz, bzz)
    pitch = math.asin(max(-1.0, min(1.0, -bxz)))
    yaw = math.atan2(bxy, bxx)
    return roll, pitch, yaw


class PositionController:
    """Streaming PX4-style position/velocity/acceleration controller."""

    def __init__(self, gains: PositionGains) -> None:
        self.gains = gains
        self.vel_int = [0.0, 0.0, 0.0]
        self.thr_sp: Vec3 = (0.0, 0.0, 0.0)
        self.acc_sp_z = 0.0

    def reset(self) -> None:
        """Zero the velocity integrators (on ground, on mode entry)."""
        self.vel_int = [0.0, 0.0, 0.0]

    def handover_hover_thrust(self, previous: float, new: float) -> None:
        """Hover thrust changes from ``previous`` to ``new``: shift the vertical integrator so
        that the last acceleration setpoint still gives the same thrust.

        The thrust is ``T = a·H/g − H`` with ``a`` the (NED) acceleration setpoint; keeping
        ``T`` with ``H → H'`` needs ``a' = (a − g)·H/H' + g``, so ``a' − a`` is added.
        """
        if new <= 0.0:
            return
        a = self.acc_sp_z
        self.vel_int[2] += (a - GRAVITY_M_S2) * previous / new + GRAVITY_M_S2 - a

    def update(self, *, pos: Vec3, vel: Vec3, acc: Vec3, pos_sp: Vec3, vel_ff: Vec3,
               acc_ff: Vec3, yaw_sp: float, hover_thrust: float,
               dt_s: float) -> AttitudeThrust:
        """One control step; ``acc`` is the estimated acceleration used by the D term (m/s²)."""
        g = self.gains
        # --- position P -> velocity setpoint
        pvx = (pos_sp[0] - pos[0]) * g.pos_p_xy
        pvy = (pos_sp[1] - pos[1]) * g.pos_p_xy
        pvz = (pos_sp[2] - pos[2]) * g.pos_p_z
        vsx = _add_if_not_nan(vel_ff[0], pvx)
        vsy = _add_if_not_nan(vel_ff[1], pvy)
        vsz = _add_if_not_nan(vel_ff[2], pvz)
        pvx, pvy = _nan_to_zero(pvx), _nan_to_zero(pvy)
        if _FINITE(vsx) and _FINITE(vsy):
            vsx, vsy = _constrain_xy(pvx, pvy, vsx - pvx, vsy - pvy, g.vel_max_xy)
        if _FINITE(vsz):
            vsz = min(max(vsz, -g.vel_max_up), g.vel_max_dn)
        # --- velocity PID -> acceleration setpoint
        ex, ey, ez = vsx - vel[0], vsy - vel[1], vsz - vel[2]
        vi = self.vel_int
        asx = _add_if_not_nan(acc_ff[0], ex * g.vel_p_xy + vi[0] - acc[0] * g.vel_d_xy)
        asy = _add_if_not_nan(acc_ff[1], ey * g.vel_p_xy + vi[1] - acc[1] * g.vel_d_xy)
        asz = _add_if_not_nan(acc_ff[2], ez * g.vel_p_z + vi[2] - acc[2] * g.vel_d_z)
        asx, asy, asz = _nan_to_zero(asx), _nan_to_zero(asy), _nan_to_zero(asz)
        self.acc_sp_z = asz
        # --- acceleration -> thrust vector
        bzx, bzy, bzz = -asx, -asy, GRAVITY_M_S2 - asz
        n = math.sqrt(bzx * bzx + bzy * bzy + bzz * bzz)
        bzx, bzy, bzz = bzx / n, bzy / n, bzz / n
        bzx, bzy, bzz = _limit_tilt(bzx, bzy, bzz, g.tilt_max_rad)
        thr_ned_z = asz * (hover_thrust / GRAVITY_M_S2) - hover_thrust
        collective = min(thr_ned_z / bzz, -g.thr_min)
        tx, ty, tz = bzx * collective, bzy * collective, bzz * collective
        # vertical anti-windup
        if (tz >= -g.thr_min and ez >= 0.0) or (tz <= -g.thr_max and ez <= 0.0):
            ez = 0.0
        # prioritise vertical thrust, keep a horizontal margin
        txy = math.sqrt(tx * tx + ty * ty)
        thr_max_sq = g.thr_max * g.thr_max
        alloc_xy = min(txy, g.thr_xy_margin)
        tz = max(tz, -math.sqrt(max(thr_max_sq - alloc_xy * alloc_xy, 0.0)))
        rem = thr_max_sq - tz * tz
        thr_max_xy = math.sqrt(rem) if rem > 0.0 else 0.0
        if txy > thr_max_xy:
            scale = thr_max_xy / txy
            tx, ty = tx * scale, ty * scale
        # horizontal tracking anti-windup
        k_acc = GRAVITY_M_S2 / hover_thrust
        pax, pay = tx * k_acc, ty * k_acc
        if asx * asx + asy * asy > pax * pax + pay * pay:
            arw = 2.0 / g.vel_p_xy
            ex -= arw * (asx - pax)
            ey -= arw * (asy - pay)
        vi[0] += _nan_to_zero(ex) * g.vel_i_xy * dt_s
        vi[1] += _nan_to_zero(ey) * g.vel_i_xy * dt_s
        vi[2] += _nan_to_zero(ez) * g.vel_i_z * dt_s
        vi[2] = min(max(vi[2], -GRAVITY_M_S2), GRAVITY_M_S2)
        self.thr_sp = (tx, ty, tz)
        roll, pitch, yaw = attitude_from_thrust(tx, ty, tz, yaw_sp)
        return AttitudeThrust(roll, pitch, yaw, math.sqrt(tx * tx + ty * ty + tz * tz),
                              (tx, ty, tz))


def _constrain_xy(px: float, py: float, fx: float, fy: float,
                  vmax: float) -> tuple[float, float]:
    """PX4 ``ControlMath::constrainXY``: prefer the position part ``p`` over feed-forward ``f``."""
    sx, sy = px + fx, py + fy
    if math.hypot(sx, sy) <= vmax:
        return sx, sy
    pn = math.hypot(px, py)
    if pn >= vmax:
        return px / pn * vmax, py / pn * vmax
    fn = math.hypot(fx, fy)
    if fn < 1e-9:
        return px, py
    # find s ≥ 0 with |p + s·f̂| = vmax
    ux, uy = fx / fn, fy / fn
    b = px * ux + py * uy
    c = pn * pn - vmax * vmax
    s = -b + math.sqrt(max(b * b - c, 0.0))
    return px + s * ux, py + s * uy


def _limit_tilt(bx: float, by: float, bz: float, max_rad: float) -> tuple[float, float, float]:
    """PX4 ``ControlMath::limitTilt`` against world up (0, 0, 1) in body-z convention."""
    angle = math.acos(max(-1.0, min(1.0, bz)))
    if angle <= max_rad:
        return bx, by, bz
    rn = math.hypot(bx, by)
    rx, ry = (bx / rn, by / rn) if rn > 1e-9 else (1.0, 0.0)
    s, c = math.sin(max_rad), math.cos(max_rad)
    return s * rx, s * ry, c
