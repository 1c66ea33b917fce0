"""The opt-in height estimator (``estimator = "height_filter"``) and the PX4-chain HTE."""

from __future__ import annotations

import math
import statistics

import pytest

from sitl.config import GRAVITY_M_S2, PlantConfig
from sitl.estimator import HeightEstimator
from sitl.hover_thrust import HoverThrustEstimator
from sitl.vehicle import SimVehicle

_DT = 0.01


def _cfg(**kw: float | str) -> PlantConfig:
    base: dict[str, float | str] = {"estimator": "height_filter", "est_height_noise_m": 0.0,
                                    "est_output_tau_s": 0.0}
    return PlantConfig.model_validate({**base, **kw})


def _run(est: HeightEstimator, n: int, z_of_t: float = -1.0, t0: float = 0.0) -> None:
    for k in range(n):
        est.update(time_s=t0 + k * _DT, z_true_m=z_of_t, az_true_m_s2=0.0, dt_s=_DT)


def test_tracks_motion_through_the_accelerometer_without_lag() -> None:
    """Noise-free: a 1 Hz, 0.3 m oscillation with its true acceleration is followed within
    3 cm (what sampling a 12 m/s² acceleration at 100 Hz costs) and the error does not grow;
    without the accelerometer the filter alone would lag it by far more."""
    def worst(use_accel: bool) -> tuple[float, float]:
        est = HeightEstimator(_cfg(est_bandwidth_rad_s=0.5))
        w = 2.0 * math.pi
        errs = []
        for k in range(3000):
            t = k * _DT
            z = -1.0 - 0.3 * math.cos(w * t)
            az = 0.3 * w * w * math.cos(w * t) if use_accel else 0.0
            est.update(time_s=t, z_true_m=z, az_true_m_s2=az, dt_s=_DT,
                       vz_true_m_s=0.3 * w * math.sin(w * t))
            errs.append(abs(est.z_m - z))
        return max(errs[1000:2000]), max(errs[2000:])

    early, late = worst(True)
    assert late < 0.03
    assert late <= early + 1e-9
    assert worst(False)[1] > 0.2


def test_height_step_is_followed_with_the_filter_lag() -> None:
    """A step of the height fixes alone (no acceleration) is followed as the complementary
    filter's fix-to-estimate response (2ωs + ω²)/(s + ω)²: its step response
    1 − (1 − ωt)·e^(−ωt) reaches 50 % at ωt = 0.3149 (scipy.signal.step of that system)."""
    from scipy import signal

    w = 1.0
    t_ref, y_ref = signal.step(([2.0 * w, w * w], [1.0, 2.0 * w, w * w]), N=20001, T=None)
    t50_ref = float(t_ref[next(i for i, y in enumerate(y_ref) if y >= 0.5)])
    assert t50_ref == pytest.approx(0.3149 / w, rel=0.01)
    est = HeightEstimator(_cfg(est_bandwidth_rad_s=w, est_height_rate_hz=100.0))
    _run(est, 100)
    assert est.z_m == pytest.approx(-1.0, abs=1e-9)
    t50 = None
    for k in range(1000):
        est.update(time_s=1.0 + k * _DT, z_true_m=-2.0, az_true_m_s2=0.0, dt_s=_DT)
        if t50 is None and est.z_m <= -1.5:
            t50 = k * _DT
    assert t50 == pytest.approx(t50_ref, abs=0.015)
    assert est.z_m == pytest.approx(-2.0, abs=0.05)


def test_height_delay_shifts_the_fixes() -> None:
    """With a 0.2 s fix delay the step is seen 0.2 s later."""
    def t50(delay: float) -> float:
        est = HeightEstimator(_cfg(est_bandwidth_rad_s=2.0, est_height_rate_hz=100.0,
                                   est_height_delay_s=delay))
        _run(est, 200)
        for k in range(1000):
            est.update(time_s=2.0 + k * _DT, z_true_m=-2.0, az_true_m_s2=0.0, dt_s=_DT)
            if est.z_m <= -1.5:
                return k * _DT
        raise AssertionError("never reached 50 %")

    assert t50(0.2) - t50(0.0) == pytest.approx(0.2, abs=0.03)


def test_bias_is_bounded_and_has_the_configured_spread() -> None:
    """The Gauss–Markov bias stays within 5σ over 2000 s and its spread is the configured one
    (±20 %); it is an offset of the estimate on the ground as well."""
    est = HeightEstimator(_cfg(est_bias_std_m=0.3, est_bias_time_s=20.0, seed=3))
    biases = []
    for k in range(200000):
        est.update(time_s=k * _DT, z_true_m=0.0, az_true_m_s2=0.0, dt_s=_DT)
        if k % 100 == 0:
            biases.append(est.bias_m)
    assert max(abs(b) for b in biases) < 5 * 0.3
    assert statistics.pstdev(biases) == pytest.approx(0.3, rel=0.2)
    # the estimate follows the biased fixes: estimate − truth ≈ bias (up positive)
    assert -est.z_m == pytest.approx(est.bias_m, abs=0.1)


def test_seeded_and_deterministic() -> None:
    """Same seed → the same estimate sequence; another seed → a different one."""
    def seq(seed: int) -> list[float]:
        est = HeightEstimator(_cfg(est_height_noise_m=0.5, est_accel_noise_m_s2=0.7,
                                   est_bias_std_m=0.3, seed=seed))
        out = []
        for k in range(500):
            est.update(time_s=k * _DT, z_true_m=-1.0, az_true_m_s2=0.0, dt_s=_DT)
            out.append(est.z_m)
        return out

    assert seq(1) == seq(1)
    assert seq(1) != seq(2)


def test_autopilot_holds_its_estimate_not_the_truth() -> None:
    """With a 0.3 m bias the vehicle holds 1 m in its estimate, i.e. 0.3 m lower in truth."""
    cfg = _cfg(est_bias_mean_m=0.3, est_bandwidth_rad_s=1.0, est_height_noise_m=0.0)
    v = SimVehicle(cfg)
    v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(15.0)
    assert -v.autopilot.nav_position()[2] == pytest.approx(1.0, abs=0.03)
    assert -v.state().position_ned_m[2] == pytest.approx(0.7, abs=0.03)


@pytest.mark.parametrize("px4_v116", [False, True])
def test_hte_converges_after_a_mass_change(px4_v116: bool) -> None:
    """Both HTE variants re-converge on a new hover thrust after a step of the true one
    (synthetic: the vehicle accelerates as the thrust/hover ratio says, with noise)."""
    import random

    rng = random.Random(5)
    hte = HoverThrustEstimator(hover_init=0.5, px4_v116=px4_v116)
    true_hover = 0.56
    thrust = 0.56
    for k in range(12000):
        if k == 3000:
            true_hover = 0.49  # payload gone
        acc = GRAVITY_M_S2 * thrust / true_hover - GRAVITY_M_S2 + rng.gauss(0.0, 0.5)
        hte.update(acc_up_m_s2=acc, thrust_up_norm=thrust, dt_s=_DT)
        if k == 2999:
            assert hte.output() == pytest.approx(0.56, abs=0.01)
        # a controller would move the thrust towards the estimate
        thrust += 0.02 * (hte.output() - thrust)
    assert hte.output() == pytest.approx(0.49, abs=0.01)


def test_innovation_low_pass_slower_than_the_filter_is_rejected() -> None:
    """The innovation low-pass is inside the filter loop: τ·ω > 0.25 is a config error."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="est_output_tau_s"):
        PlantConfig(estimator="height_filter", est_bandwidth_rad_s=10.0, est_output_tau_s=0.25)


def test_accel_weight_under_reports_fast_motion() -> None:
    """With est_accel_weight k the estimate first follows a climb driven by a constant
    acceleration by k of the true displacement (the fixes are far slower), then catches up."""
    def displacement(k: float) -> tuple[float, float, float]:
        est = HeightEstimator(_cfg(est_bandwidth_rad_s=0.2, est_accel_weight=k,
                                   est_height_rate_hz=100.0))
        _run(est, 100)
        z0 = est.z_m
        z = -1.0
        v = 0.0
        for k_step in range(50):  # 0.5 s at -1 m/s² (up)
            v -= 1.0 * _DT
            z += v * _DT
            est.update(time_s=1.0 + k_step * _DT, z_true_m=z, az_true_m_s2=-1.0, dt_s=_DT)
        short = (est.z_m - z0) / (z - (-1.0))
        for k_step in range(50):  # 0.5 s at +1 m/s²: the climb stops
            v += 1.0 * _DT
            z += v * _DT
            est.update(time_s=1.5 + k_step * _DT, z_true_m=z, az_true_m_s2=1.0, dt_s=_DT)
        for k_step in range(3000):  # 30 s at rest
            est.update(time_s=2.0 + k_step * _DT, z_true_m=z, az_true_m_s2=0.0, dt_s=_DT)
        return short, est.z_m, z

    short_full, _, _ = displacement(1.0)
    short_part, z_end, z_true = displacement(0.8)
    assert short_full == pytest.approx(1.0, abs=0.05)
    assert short_part == pytest.approx(0.8, abs=0.05)
    assert z_end == pytest.approx(z_true, abs=0.02)


def test_damping_sets_the_fix_response() -> None:
    """With ``est_damping`` ζ a step of the height fixes is followed as
    (2ζωs + ω²)/(s² + 2ζωs + ω²): the time to 50 % and the overshoot are that system's
    (scipy.signal.step); ζ = 1 is the critically damped filter of the other tests."""
    from scipy import signal

    w, zeta = 2.0, 0.5
    t_ref, y_ref = signal.step(([2.0 * zeta * w, w * w], [1.0, 2.0 * zeta * w, w * w]), N=20001)
    t50_ref = float(t_ref[next(i for i, y in enumerate(y_ref) if y >= 0.5)])
    est = HeightEstimator(_cfg(est_bandwidth_rad_s=w, est_damping=zeta, est_height_rate_hz=100.0))
    _run(est, 100)
    t50 = None
    low = -1.0
    for k in range(1000):
        est.update(time_s=1.0 + k * _DT, z_true_m=-2.0, az_true_m_s2=0.0, dt_s=_DT)
        low = min(low, est.z_m)
        if t50 is None and est.z_m <= -1.5:
            t50 = k * _DT
    assert t50 == pytest.approx(t50_ref, abs=0.015)
    assert -1.0 - low == pytest.approx(max(y_ref), rel=0.02)  # overshoot (≈ 1.3 at ζ = 0.5)
    assert max(y_ref) > 1.2


@pytest.mark.parametrize("zeta", [0.5, 1.0])
def test_accel_noise_gives_the_predicted_height_error(zeta: float) -> None:
    """White accelerometer noise σ_a per tick drives the height error through
    1/(s² + 2ζωs + ω²): its SD is σ_a·√(dt/(4ζω³)) (±15 % over 1000 s)."""
    sa, w = 1.2, 2.5
    est = HeightEstimator(_cfg(est_bandwidth_rad_s=w, est_damping=zeta, est_height_rate_hz=100.0,
                               est_accel_noise_m_s2=sa, seed=4))
    err = []
    for k in range(100000):
        est.update(time_s=k * _DT, z_true_m=-1.0, az_true_m_s2=0.0, dt_s=_DT)
        if k >= 500:
            err.append(est.z_m + 1.0)
    expected = sa * math.sqrt(_DT / (4.0 * zeta * w**3))
    assert statistics.pstdev(err) == pytest.approx(expected, rel=0.15)
