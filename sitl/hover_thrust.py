"""PX4-style hover-thrust estimator (``ZeroOrderHoverThrustEkf``), one-state Kalman filter.

Measurement model (up-positive vertical acceleration, m/s²): ``acc_z = g·thrust_z/hover − g``
with ``thrust_z`` the vertical component of the normalised thrust setpoint. Process noise
``HTE_HT_NOISE²`` (1/s)², innovation gate ``HTE_ACC_GATE`` (σ), initial std-dev
``HTE_HT_ERR_INIT``, output clamped to ``MPC_THR_HOVER ± HTE_THR_RANGE``. After a sudden mass
change the signed, low-passed innovation test ratio exceeds 0.2 and the state variance is bumped
so that it re-converges (as in PX4). Fused only in air under altitude/position control.

``px4_v116=True`` (the PX4 chain of the SIH preset) follows PX4 v1.16's filter more closely: the
variance is bumped only while measurements are being rejected, the state is clamped to the
hover range as it is updated, and the measurement noise is learnt with a 2 s time constant from
the residual minus its low-passed mean. The default keeps the original behaviour.

>>> est = HoverThrustEstimator(hover_init=0.5)
>>> for _ in range(2000):
...     est.update(acc_up_m_s2=9.80665 * 0.55 / 0.6 - 9.80665, thrust_up_norm=0.55, dt_s=0.01)
>>> round(est.hover_thrust, 2)
0.6
"""

from __future__ import annotations

import math

from sitl.config import GRAVITY_M_S2

__all__ = ["HoverThrustEstimator"]


class HoverThrustEstimator:
    """One-state EKF on the hover thrust (normalised 0..1)."""

    def __init__(self, *, hover_init: float, noise: float = 0.0036, acc_gate: float = 3.0,
                 err_init: float = 0.1, thr_range: float = 0.2, px4_v116: bool = False) -> None:
        self.hover_param = hover_init
        self.hover_thrust = hover_init
        self.state_var = err_init * err_init
        self.process_var = noise * noise
        self.acc_var = 5.0
        self.gate = acc_gate
        self.thr_range = thr_range
        self.test_ratio_lpf = 0.0
        self.residual_lpf = 0.0
        self.px4_v116 = px4_v116

    @property
    def valid(self) -> bool:
        """PX4 publishes the estimate as valid once its variance is small."""
        return self.state_var < 0.001

    def output(self) -> float:
        """Estimate clamped to ``hover_param ± thr_range``."""
        lo, hi = self.hover_param - self.thr_range, self.hover_param + self.thr_range
        return min(max(self.hover_thrust, lo), hi)

    def update(self, *, acc_up_m_s2: float, thrust_up_norm: float, dt_s: float) -> None:
        """Predict by ``dt_s`` and fuse one (acceleration, thrust) pair."""
        if self.px4_v116:
            self._update_px4(acc_up_m_s2, thrust_up_norm, dt_s)
            return
        g = GRAVITY_M_S2
        self.state_var += self.process_var * dt_s * dt_s
        ht = self.hover_thrust
        h = -g * thrust_up_norm / (ht * ht)
        innov_var = h * h * self.state_var + self.acc_var
        innov = acc_up_m_s2 - (g * thrust_up_norm / ht - g)
        test_ratio = innov * innov / (self.gate * self.gate * innov_var)
        residual = innov
        if test_ratio < 1.0:
            k = self.state_var * h / innov_var
            self.hover_thrust = min(max(ht + k * innov, 0.1), 0.9)
            self.state_var = min(max((1.0 - k * h) * self.state_var, 1e-10), 1.0)
            residual = acc_up_m_s2 - (g * thrust_up_norm / self.hover_thrust - g)
        alpha = dt_s / (1.0 + dt_s)
        signed = math.copysign(test_ratio, innov)
        self.test_ratio_lpf = (1.0 - alpha) * self.test_ratio_lpf + alpha * min(signed, 1.0)
        self.residual_lpf = (1.0 - alpha) * self.residual_lpf + alpha * residual
        r = residual * residual + h * h * self.state_var
        self.acc_var = min(max((1.0 - alpha) * self.acc_var + alpha * r, 1.0), 400.0)
        if abs(self.test_ratio_lpf) > 0.2:
            self.state_var += 1000.0 * self.process_var * dt_s * dt_s

    def _update_px4(self, acc_up_m_s2: float, thrust_up_norm: float, dt_s: float) -> None:
        g = GRAVITY_M_S2
        self.state_var += self.process_var * dt_s * dt_s
        ht = self.hover_thrust
        h = -g * thrust_up_norm / (ht * ht)
        innov_var = max(h * h * self.state_var + self.acc_var, self.acc_var)
        innov = acc_up_m_s2 - (g * thrust_up_norm / ht - g)
        test_ratio = innov * innov / (self.gate * self.gate * innov_var)
        residual = innov
        if test_ratio < 1.0:
            k = self.state_var * h / innov_var
            lo, hi = self.hover_param - self.thr_range, self.hover_param + self.thr_range
            self.hover_thrust = min(max(ht + k * innov, lo), hi)
            self.state_var = min(max((1.0 - k * h) * self.state_var, 1e-10), 1.0)
            residual = acc_up_m_s2 - (g * thrust_up_norm / self.hover_thrust - g)
        elif abs(self.test_ratio_lpf) > 0.2:
            self.state_var += 1000.0 * self.process_var * dt_s * dt_s
        alpha = dt_s / (1.0 + dt_s)
        signed = math.copysign(min(test_ratio, 1.0), innov)
        self.residual_lpf = (1.0 - alpha) * self.residual_lpf + alpha * residual
        self.test_ratio_lpf = (1.0 - alpha) * self.test_ratio_lpf + alpha * signed
        alpha_n = dt_s / (2.0 + dt_s)
        r = residual - self.residual_lpf
        self.acc_var = min(max((1.0 - alpha_n) * self.acc_var
                               + alpha_n * (r * r + h * h * self.state_var), 1.0), 400.0)
