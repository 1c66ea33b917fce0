"""Multicopter inner loops in the structure of PX4 v1.16: attitude P, rate PID, quad-X mixer.

Used by the rigid-body plant (``attitude_model = "rigid_body"``): the autopilot's position
controller sets an attitude and a collective thrust at its own rate; this module turns them into
four rotor commands at ``inner_loop_rate_hz``, as PX4's mc_att_control → mc_rate_control →
control_allocator chain does.

* Attitude (quaternions, body FRD → world NED): the tilt is corrected first — the shortest
  rotation that puts the current body z axis on the desired one — and only a fraction
  ``yaw_weight`` of the remaining rotation about body z is blended in. The body-rate setpoint is
  ``2·sign(q_e,w)·q_e,xyz`` times the gains, the yaw gain divided by the weight so that a pure yaw
  error is still corrected with ``MC_YAW_P``; each axis is limited to its maximum rate.
* Rates: ``τ = K·(P·e + I − D·ω̇)`` with ``e = ω_sp − ω``, ``ω`` through a first-order low-pass at
  IMU_GYRO_CUTOFF, ``ω̇`` the derivative of that through a low-pass at IMU_DGYRO_CUTOFF (PX4 uses
  second-order filters; first order keeps this small). The integrator gain fades with large
  errors (× max(0, 1 − (e/400°/s)²)), is clamped to the INT_LIM and is held at zero on the
  ground. ``τ`` is normalised torque (−1..1 per axis).
* Mixer: the normalised pseudo-inverse of PX4's quad-X effectiveness (rotors 0 front-right,
  1 rear-left, 2 front-left, 3 rear-right; 0 and 1 spin so that their reaction torque is +yaw):
  roll and pitch get ±1/√2 per rotor, yaw ±1, thrust 1. Roll/pitch are fitted into [0, 1] first
  by shifting the collective (scaled down only if their spread alone exceeds 1), yaw is then
  reduced until it fits; finally each rotor's thrust fraction is mapped through the inverse of
  the THR_MDL_FAC curve ``f(u) = (1 − k)·u + k·u²``.

>>> ctl = InnerLoop(RateGains.px4_default(), rate_hz=400.0)
>>> u = ctl.update(q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), q_sp=(1.0, 0.0, 0.0, 0.0),
...                thrust_norm=0.5, landed=False)
>>> [round(c, 6) for c in u]
[0.5, 0.5, 0.5, 0.5]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.plant_math import Quat, quat_conj, quat_mul, rotate

__all__ = ["InnerLoop", "RateGains"]

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
MIX_ROLL = (-_INV_SQRT2, _INV_SQRT2, _INV_SQRT2, -_INV_SQRT2)
MIX_PITCH = (_INV_SQRT2, -_INV_SQRT2, _INV_SQRT2, -_INV_SQRT2)
MIX_YAW = (1.0, 1.0, -1.0, -1.0)
_I_FADE_RAD_S = math.radians(400.0)


@dataclass(slots=True)
class RateGains:
    """Attitude P (1/s), rate PID (normalised torque per rad/s, per rad, per rad/s²), limits."""

    att_p: tuple[float, float, float]
    yaw_weight: float
    rate_max_rad_s: tuple[float, float, float]
    rate_p: tuple[float, float, float]
    rate_i: tuple[float, float, float]
    rate_d: tuple[float, float, float]
    rate_k: tuple[float, float, float]
    int_lim: tuple[float, float, float]
    gyro_cutoff_hz: float
    dgyro_cutoff_hz: float
    thr_mdl_fac: float

    @classmethod
    def px4_default(cls) -> RateGains:
        """PX4 v1.16 defaults (MC_*_P, MC_*RATE_*, IMU_*GYRO_CUTOFF, THR_MDL_FAC 0)."""
        r = math.radians
        return cls((6.5, 6.5, 2.8), 0.4, (r(220.0), r(220.0), r(200.0)), (0.15, 0.15, 0.2),
                   (0.2, 0.2, 0.1), (0.003, 0.003, 0.0), (1.0, 1.0, 1.0), (0.3, 0.3, 0.3),
                   40.0, 30.0, 0.0)


def _lp_alpha(cutoff_hz: float, dt_s: float) -> float:
    """First-order low-pass blend factor (1 = no filtering when the cutoff is 0 or off)."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class InnerLoop:
    """Attitude + rate controller + mixer, stepped at ``rate_hz``."""

    def __init__(self, gains: RateGains, *, rate_hz: float) -> None:
        self.dt_s = 1.0 / rate_hz
        self.integral = [0.0, 0.0, 0.0]
        self.rates_f = [0.0, 0.0, 0.0]
        self.rates_dot_f = [0.0, 0.0, 0.0]
        self.rate_sp = (0.0, 0.0, 0.0)
        self.torque = (0.0, 0.0, 0.0)
        self.set_gains(gains)

    def set_gains(self, gains: RateGains) -> None:
        """Replace the gains (parameter change); filters and integrators are kept."""
        self.gains = gains
        self._a_gyro = _lp_alpha(gains.gyro_cutoff_hz, self.dt_s)
        self._a_dgyro = _lp_alpha(gains.dgyro_cutoff_hz, self.dt_s)

    def reset(self) -> None:
        """Zero the rate integrators."""
        self.integral = [0.0, 0.0, 0.0]

    def attitude_rate_setpoint(self, q: Quat, q_sp: Quat) -> tuple[float, float, float]:
        """Body-rate setpoint (rad/s) from the attitude error, tilt prioritised over yaw."""
        g = self.gains
        ez = rotate(q, (0.0, 0.0, 1.0))
        ez_d = rotate(q_sp, (0.0, 0.0, 1.0))
        # shortest world-frame rotation taking ez onto ez_d
        cx = ez[1] * ez_d[2] - ez[2] * ez_d[1]
        cy = ez[2] * ez_d[0] - ez[0] * ez_d[2]
        cz = ez[0] * ez_d[1] - ez[1] * ez_d[0]
        dot = ez[0] * ez_d[0] + ez[1] * ez_d[1] + ez[2] * ez_d[2]
        w = 1.0 + dot
        if w < 1e-6:  # opposite axes: turn about body x
            q_tilt: Quat = (0.0, 1.0, 0.0, 0.0)
            q_red = quat_mul(q, q_tilt)
        else:
            n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
            q_red = quat_mul((w / n, cx / n, cy / n, cz / n), q)
        # remaining rotation (about body z), scaled by the yaw weight
        qm = quat_mul(quat_conj(q_red), q_sp)
        yaw_err = 2.0 * math.atan2(qm[3], qm[0])
        yaw_err = (yaw_err + math.pi) % (2.0 * math.pi) - math.pi
        half = 0.5 * g.yaw_weight * yaw_err
        q_goal = quat_mul(q_red, (math.cos(half), 0.0, 0.0, math.sin(half)))
        qe = quat_mul(quat_conj(q), q_goal)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        yaw_p = g.att_p[2] / g.yaw_weight if g.yaw_weight > 1e-4 else 0.0
        out = (s * qe[1] * g.att_p[0], s * qe[2] * g.att_p[1], s * qe[3] * yaw_p)
        lim = g.rate_max_rad_s
        return (min(max(out[0], -lim[0]), lim[0]), min(max(out[1], -lim[1]), lim[1]),
                min(max(out[2], -lim[2]), lim[2]))

    def rate_control(self, rates: tuple[float, float, float],
                     rate_sp: tuple[float, float, float],
                     landed: bool) -> tuple[float, float, float]:
        """Normalised torque (−1..1 per axis) from measured and desired body rates (rad/s)."""
        g = self.gains
        dt = self.dt_s
        tau = [0.0, 0.0, 0.0]
        for i in range(3):
            prev = self.rates_f[i]
            rf = prev + (rates[i] - prev) * self._a_gyro
            self.rates_f[i] = rf
            d_raw = (rf - prev) / dt
            self.rates_dot_f[i] += (d_raw - self.rates_dot_f[i]) * self._a_dgyro
            e = rate_sp[i] - rf
            tau[i] = g.rate_k[i] * (g.rate_p[i] * e + self.integral[i]
                                    - g.rate_d[i] * self.rates_dot_f[i])
            if landed:
                self.integral[i] = 0.0
            else:
                fade = max(0.0, 1.0 - (e / _I_FADE_RAD_S) ** 2)
                lim = g.int_lim[i]
                self.integral[i] = min(max(self.integral[i] + fade * g.rate_i[i] * e * dt,
                                           -lim), lim)
            tau[i] = min(max(tau[i], -1.0), 1.0)
        return tau[0], tau[1], tau[2]

    def mix(self, torque: tuple[float, float, float], thrust_norm: float) -> list[float]:
        """Four rotor commands (0..1) from normalised torque and collective thrust."""
        tx, ty, tz = torque
        thrust = min(max(thrust_norm, 0.0), 1.0)
        rp = [MIX_ROLL[i] * tx + MIX_PITCH[i] * ty for i in range(4)]
        spread = max(rp) - min(rp)
        if spread > 1.0:
            rp = [c / spread for c in rp]
        lo, hi = thrust + min(rp), thrust + max(rp)
        if hi > 1.0:
            thrust -= hi - 1.0
        elif lo < 0.0:
            thrust -= lo
        base = [thrust + c for c in rp]
        yaw_scale = 1.0
        for i in range(4):
            y = MIX_YAW[i] * tz
            if base[i] + y > 1.0 and y > 0.0:
                yaw_scale = min(yaw_scale, max(1.0 - base[i], 0.0) / y)
            elif base[i] + y < 0.0 and y < 0.0:
                yaw_scale = min(yaw_scale, max(base[i], 0.0) / -y)
        k = self.gains.thr_mdl_fac
        out = []
        for i in range(4):
            f = min(max(base[i] + MIX_YAW[i] * tz * yaw_scale, 0.0), 1.0)
            if k > 1e-9:
                a = 1.0 - k
                f = (-a + math.sqrt(a * a + 4.0 * k * f)) / (2.0 * k)
            out.append(f)
        return out

    def update(self, *, q: Quat, rates: tuple[float, float, float], q_sp: Quat,
               thrust_norm: float, landed: bool) -> list[float]:
        """One inner-loop step: attitude → rate setpoint → torque → four rotor commands."""
        self.rate_sp = self.attitude_rate_setpoint(q, q_sp)
        self.torque = self.rate_control(rates, self.rate_sp, landed)
        if thrust_norm <= 0.0:
            self.reset()
            return [0.0, 0.0, 0.0, 0.0]
        return self.mix(self.torque, thrust_norm)
