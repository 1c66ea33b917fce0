"""PX4-style altitude controller hosted by the daemon in thrust mode (the paper's C).

Per sample k (``dt_s`` seconds, altitude up-positive):

1. velocity estimate from the measured altitude — backward difference, first-order low pass
   (pole ``α = exp(−2π·vel_lp_hz·dt_s)``, unit DC gain):
   ``v̂(k) = α·v̂(k−1) + (1 − α)·(z(k) − z(k−1))/dt_s``;
2. P on position: ``v_sp = MPC_Z_P·(z_ref − z)``, clamped to
   [−MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP] m/s;
3. PID on velocity (PX4 ``PositionControl::_velocityControl`` order: the output uses the
   integral from before this sample's update):
   ``a = P·e_v + I(k) − D·(v̂(k) − v̂(k−1))/dt_s`` with ``e_v = v_sp − v̂``, then
   ``I(k+1) = I(k) + MPC_Z_VEL_I_ACC·e_v·dt_s`` (m/s²);
4. thrust ``= MPC_THR_HOVER·(1 + a/g)`` clamped to [MPC_THR_MIN, MPC_THR_MAX].

Anti-windup: conditional integration — the integrator is frozen on a sample whose thrust
saturated when ``e_v`` would push further into that limit.

:meth:`AltitudeController.lti` returns the exact unsaturated LTI map from the tracking error
``e = z_ref − z`` (constant reference) to the thrust deviation ``thrust − MPC_THR_HOVER`` —
the C used in the design (simulated system, eq. 19).

>>> ctl = AltitudeController(AltitudeGains(), dt_s=0.01)
>>> ctl.reset(z_m=1.0)
>>> round(ctl.step(z_m=1.0, z_ref_m=1.0), 6)
0.5
>>> round(ctl.lti().dcgain(), 3)
inf
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from .lti import DiscreteTF

__all__ = ["GRAVITY_M_S2", "AltitudeController", "AltitudeGains"]

GRAVITY_M_S2 = 9.80665


class AltitudeGains(BaseModel):
    """Gains with PX4 parameter names (PX4 defaults; ``vel_lp_hz`` is ours)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    MPC_Z_P: float = Field(1.0, ge=0.0, description="position P gain, 1/s")
    MPC_Z_VEL_P_ACC: float = Field(4.0, ge=0.0, description="velocity P gain, 1/s")
    MPC_Z_VEL_I_ACC: float = Field(2.0, ge=0.0, description="velocity I gain, 1/s²")
    MPC_Z_VEL_D_ACC: float = Field(0.0, ge=0.0, description="velocity D gain, dimensionless")
    MPC_Z_VEL_MAX_UP: float = Field(3.0, gt=0.0, description="max climb rate, m/s")
    MPC_Z_VEL_MAX_DN: float = Field(1.5, gt=0.0, description="max descent rate, m/s")
    MPC_THR_HOVER: float = Field(0.5, gt=0.0, lt=1.0, description="hover thrust, normalised")
    MPC_THR_MIN: float = Field(0.12, ge=0.0, le=1.0, description="min thrust, normalised")
    MPC_THR_MAX: float = Field(1.0, ge=0.0, le=1.0, description="max thrust, normalised")
    vel_lp_hz: float = Field(5.0, gt=0.0, description="velocity-estimate low-pass cutoff, Hz")


class AltitudeController:
    """Streaming altitude controller; ``dt_s`` is the sample time in seconds."""

    def __init__(self, gains: AltitudeGains, *, dt_s: float = 0.01) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0 s, got {dt_s}")
        self.gains = gains
        self.dt_s = float(dt_s)
        self._alpha = math.exp(-2.0 * math.pi * gains.vel_lp_hz * self.dt_s)
        self._k = gains.MPC_THR_HOVER / GRAVITY_M_S2
        self._z_prev = 0.0
        self._v = 0.0
        self._integral = 0.0
        self.last_thrust_unsat = gains.MPC_THR_HOVER
        self.last_velocity_m_s = 0.0
        self.saturated = False

    def reset(self, *, z_m: float, thrust_norm: float | None = None, v_m_s: float = 0.0) -> None:
        """Start at altitude ``z_m`` with velocity estimate ``v_m_s`` (m/s).

        ``thrust_norm`` given: the integrator is preset so that a step with ``z_ref = z_m`` and
        zero velocity outputs it (bumpless engage); otherwise the integrator is zero.
        """
        self._z_prev = float(z_m)
        self._v = float(v_m_s)
        g = self.gains
        self._integral = 0.0
        if thrust_norm is not None:
            self._integral = (thrust_norm / g.MPC_THR_HOVER - 1.0) * GRAVITY_M_S2
        self.saturated = False

    def shift_output(self, delta_thrust: float) -> None:
        """Move the output by ``delta_thrust`` (normalised) through the integrator, so the
        next output is what it would have been plus ``delta_thrust`` (a bumpless hand-over of
        an offset another part of the loop was holding)."""
        self._integral += delta_thrust / self._k

    def step(self, z_m: float, z_ref_m: float) -> float:
        """One sample: measured and reference altitude (m) → collective thrust (normalised)."""
        g = self.gains
        dt = self.dt_s
        v_prev = self._v
        v = self._alpha * v_prev + (1.0 - self._alpha) * (z_m - self._z_prev) / dt
        self._z_prev = z_m
        self._v = v
        self.last_velocity_m_s = v
        v_sp = g.MPC_Z_P * (z_ref_m - z_m)
        v_sp = min(g.MPC_Z_VEL_MAX_UP, max(-g.MPC_Z_VEL_MAX_DN, v_sp))
        e_v = v_sp - v
        a = g.MPC_Z_VEL_P_ACC * e_v + self._integral - g.MPC_Z_VEL_D_ACC * (v - v_prev) / dt
        thrust = g.MPC_THR_HOVER + self._k * a
        self.last_thrust_unsat = thrust
        sat_hi = thrust > g.MPC_THR_MAX
        sat_lo = thrust < g.MPC_THR_MIN
        self.saturated = sat_hi or sat_lo
        if not ((sat_hi and e_v > 0.0) or (sat_lo and e_v < 0.0)):
            self._integral += g.MPC_Z_VEL_I_ACC * e_v * dt
        return min(g.MPC_THR_MAX, max(g.MPC_THR_MIN, thrust))

    def lti(self, dt_s: float | None = None) -> DiscreteTF:
        """Exact unsaturated LTI form: ``e = z_ref − z`` → ``thrust − MPC_THR_HOVER``.

        With constant ``z_ref``, ``z(k) − z(k−1) = −(e(k) − e(k−1))``, so in z⁻¹:
        ``v̂ = −(1−α)(1 − z⁻¹)/(dt (1 − αz⁻¹))·e``, ``e_v = MPC_Z_P·e − v̂``,
        ``a = (P + I·dt·z⁻¹/(1 − z⁻¹))·e_v − D(1 − z⁻¹)/dt·v̂``, ``u = hover/g·a``.
        ``dt_s`` defaults to the controller's; another value builds the same law at that rate.
        """
        g = self.gains
        dt = self.dt_s if dt_s is None else float(dt_s)
        alpha = math.exp(-2.0 * math.pi * g.vel_lp_hz * dt)
        k = self._k

        def tf(num: list[float], den: list[float]) -> DiscreteTF:
            return DiscreteTF.from_z_inverse(num, den, dt)

        vhat = tf([-(1.0 - alpha) / dt, (1.0 - alpha) / dt], [1.0, -alpha])  # e → v̂
        e_v = tf([g.MPC_Z_P], [1.0]).parallel(vhat.series(tf([-1.0], [1.0])))
        pi = tf([g.MPC_Z_VEL_P_ACC], [1.0]).parallel(tf([0.0, g.MPC_Z_VEL_I_ACC * dt], [1.0, -1.0]))
        acc = e_v.series(pi)
        if g.MPC_Z_VEL_D_ACC != 0.0:
            d = tf([-g.MPC_Z_VEL_D_ACC / dt, g.MPC_Z_VEL_D_ACC / dt], [1.0])
            acc = acc.parallel(vhat.series(d))
        out = acc.series(tf([k], [1.0]))
        assert isinstance(out, DiscreteTF)
        return out.minreal(1e-10)
