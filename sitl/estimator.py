"""Height estimator between plant and autopilot (``estimator = "height_filter"``), EKF2-like.

PX4's EKF2 on SIH fuses the accelerometer with height fixes (GPS altitude, 8 Hz, 0.5 m noise, the
reference height source by default). What the position controller gets is an estimate that is
smooth, follows fast motion through the accelerometer, and wanders slowly around the truth. This
model keeps exactly those three features, simply:

* Prediction at every autopilot tick: ``v̂ += k_a·a_m·dt``, ``ẑ`` by the trapezoid of ``v̂``,
  ``k_a = est_accel_weight`` (1: a true complementary filter; below 1 a fast motion is
  under-reported until the fixes catch up, as PX4's GPS-based estimate on SIH did), with the
  measured vertical
  acceleration ``a_m = a_true + N(0, est_accel_noise_m_s2)``.
* Height fixes at ``est_height_rate_hz``: ``y = z_true(t − delay) − b + N(0, est_height_noise_m)``
  (NED, so an upward bias ``b`` lowers ``y``), held until the next fix. At every tick the
  innovation ``e = y − ẑ(t − delay)`` (the estimate kept in a short history) corrects the state
  as a second-order complementary filter of crossover ``ω = est_bandwidth_rad_s`` and damping
  ``ζ = est_damping``: ``ẑ += 2ζω·e·dt``, ``v̂ += ω²·e·dt`` (from the fixes to the estimate:
  ``(2ζωs + ω²)/(s² + 2ζωs + ω²)``; ζ = 1 critically damped, 0.707 the steady-state Kalman
  filter of white acceleration and height noise; the remembered trajectory moves with each
  correction). With accelerometer noise the estimate's error is that noise through
  ``1/(s² + 2ζωs + ω²)``: height error SD ``σ_a·√(dt/(4ζω³))``.
  Spreading the correction over the ticks, and low-passing ``e`` with ``est_output_tau_s``
  (EKF2_TAU_POS), keeps the estimate smooth, as EKF2's output predictor does.
* Velocity fixes (GPS velocity, optional: ``est_vel_bandwidth_rad_s`` > 0) arrive with the
  height fixes: ``w = v_true(t − delay) + N(0, est_vel_noise_m_s)``, held, and pull
  ``v̂ += ω_v·(w − v̂(t − delay))·dt``.
* The bias ``b`` is first-order Gauss–Markov (random walk with leak) around ``est_bias_mean_m``:
  stationary std-dev ``est_bias_std_m``, correlation time ``est_bias_time_s``; it is drawn from
  its stationary distribution at start, so the estimate is offset on the ground too.
* Optionally the velocity the controller sees is low-passed (``est_vel_lp_hz``, PX4's
  MPC_VEL_LP, 0 = off).

All noise comes from one ``random.Random`` seeded from the plant seed: deterministic.
Horizontal position and velocity are passed through from the plant.

>>> from sitl.config import PlantConfig
>>> est = HeightEstimator(PlantConfig(estimator="height_filter", est_height_noise_m=0.0))
>>> for k in range(500):
...     est.update(time_s=k * 0.01, z_true_m=-1.0, az_true_m_s2=0.0, dt_s=0.01)
>>> round(est.z_m, 3)
-1.0
"""

from __future__ import annotations

import math
import random
from collections import deque

from sitl.config import PlantConfig

__all__ = ["HeightEstimator"]


class HeightEstimator:
    """Complementary filter of accel + noisy, delayed height fixes with a wandering bias."""

    def __init__(self, cfg: PlantConfig) -> None:
        self.cfg = cfg
        self._rng = random.Random(cfg.seed * 15485863 + 11)
        self.z_m = 0.0
        self.vz_m_s = 0.0
        self.vz_out_m_s = 0.0
        self.az_m_s2 = 0.0
        sd = cfg.est_bias_std_m
        self.bias_dev_m = self._rng.gauss(0.0, sd) if sd > 0.0 else 0.0
        self._fix_period_s = 1.0 / cfg.est_height_rate_hz
        self._next_fix_s = 0.0
        self._truth: deque[tuple[float, float]] = deque()  # (time, true z) for delayed fixes
        self._truth_v: deque[tuple[float, float]] = deque()  # (time, true vz)
        self._hist: deque[tuple[float, float]] = deque()  # (time, ẑ) for delayed innovations
        self._hist_v: deque[tuple[float, float]] = deque()  # (time, v̂)
        self._w = cfg.est_bandwidth_rad_s
        self._fix_m: float | None = None  # latest height fix (NED, m), held
        self._vfix_m_s = 0.0  # latest velocity fix (NED, m/s), held
        self._fix_time_s = 0.0  # the time that fix describes (its capture time), s
        self._vel_lp_hz = cfg.est_vel_lp_hz
        self._innov_lp = 0.0
        self._initialised = False

    @property
    def bias_m(self) -> float:
        """Current bias of the height fixes, m (estimate − truth, up positive)."""
        return self.cfg.est_bias_mean_m + self.bias_dev_m

    def update(self, *, time_s: float, z_true_m: float, az_true_m_s2: float, dt_s: float,
               vz_true_m_s: float = 0.0) -> None:
        """Advance by ``dt_s`` to ``time_s`` with the plant's true height, vertical velocity
        and acceleration (NED)."""
        cfg = self.cfg
        rng = self._rng
        if not self._initialised:
            self._initialised = True
            self.z_m = z_true_m - self.bias_m
        a_m = az_true_m_s2 + (rng.gauss(0.0, cfg.est_accel_noise_m_s2)
                              if cfg.est_accel_noise_m_s2 > 0.0 else 0.0)
        self.az_m_s2 = a_m
        v_prev = self.vz_m_s
        self.vz_m_s += cfg.est_accel_weight * a_m * dt_s
        self.z_m += 0.5 * (v_prev + self.vz_m_s) * dt_s
        self._truth.append((time_s, z_true_m))
        self._truth_v.append((time_s, vz_true_m_s))
        self._hist.append((time_s, self.z_m))
        self._hist_v.append((time_s, self.vz_m_s))
        delay = cfg.est_height_delay_s
        while self._truth and self._truth[0][0] < time_s - delay - 1.0:
            self._truth.popleft()
            self._truth_v.popleft()
            self._hist.popleft()
            self._hist_v.popleft()
        while time_s + 1e-9 >= self._next_fix_s:
            self._next_fix_s += self._fix_period_s
            self._new_fix(time_s - delay)
        if self._fix_m is not None:
            raw = self._fix_m - self._estimate_at(time_s - delay)
            tau = cfg.est_output_tau_s
            self._innov_lp += (raw - self._innov_lp) * (
                1.0 if tau <= 0.0 else 1.0 - math.exp(-dt_s / tau))
            innov = self._innov_lp
            w = self._w
            dz = 2.0 * cfg.est_damping * w * innov * dt_s
            dv = w * w * innov * dt_s
            w_v = cfg.est_vel_bandwidth_rad_s
            if w_v > 0.0:
                v_hat = (self.vz_m_s if delay <= 0.0 else self._lookup(self._hist_v,
                                                                        time_s - delay))
                dv += w_v * (self._vfix_m_s - v_hat) * dt_s
            self.z_m += dz
            self.vz_m_s += dv
            if delay > 0.0:
                # the correction moves the whole remembered trajectory, so the next delayed
                # innovation does not count it again
                self._hist = deque((t, z + dz) for t, z in self._hist)
                self._hist_v = deque((t, v + dv) for t, v in self._hist_v)
            else:
                self._hist[-1] = (time_s, self.z_m)
                self._hist_v[-1] = (time_s, self.vz_m_s)
        if self._vel_lp_hz <= 0.0:
            self.vz_out_m_s = self.vz_m_s
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * self._vel_lp_hz * dt_s)
            self.vz_out_m_s += (self.vz_m_s - self.vz_out_m_s) * a

    def _new_fix(self, t_meas_s: float) -> None:
        cfg = self.cfg
        rng = self._rng
        period = self._fix_period_s
        if cfg.est_bias_std_m > 0.0:
            phi = math.exp(-period / cfg.est_bias_time_s)
            self.bias_dev_m = (phi * self.bias_dev_m
                               + cfg.est_bias_std_m * math.sqrt(1.0 - phi * phi)
                               * rng.gauss(0.0, 1.0))
        noise = rng.gauss(0.0, cfg.est_height_noise_m) if cfg.est_height_noise_m > 0.0 else 0.0
        self._fix_m = self._truth_at(t_meas_s) - self.bias_m + noise
        v_noise = rng.gauss(0.0, cfg.est_vel_noise_m_s) if cfg.est_vel_noise_m_s > 0.0 else 0.0
        self._vfix_m_s = self._lookup(self._truth_v, t_meas_s) + v_noise
        self._fix_time_s = t_meas_s

    def _truth_at(self, t_s: float) -> float:
        """True height at (or just before) ``t_s`` from the history."""
        return self._lookup(self._truth, t_s)

    def _estimate_at(self, t_s: float) -> float:
        """Estimate at (or just before) ``t_s`` from the history."""
        if self.cfg.est_height_delay_s <= 0.0:
            return self.z_m
        return self._lookup(self._hist, t_s)

    @staticmethod
    def _lookup(hist: deque[tuple[float, float]], t_s: float) -> float:
        value = hist[0][1]
        for t, v in hist:
            if t > t_s + 1e-9:
                break
            value = v
        return value
