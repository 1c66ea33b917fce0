"""Tests for companion.control.baseline (PX4-style altitude controller)."""

from __future__ import annotations

import numpy as np
import pydantic
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from companion.control.baseline import GRAVITY_M_S2, AltitudeController, AltitudeGains
from companion.control.lti import DiscreteTF

DT = 0.01


def _stream(ctl: AltitudeController, e: np.ndarray, z_ref: float = 1.0) -> np.ndarray:
    """Run the streaming controller on z = z_ref − e from rest at z_ref; thrust deviation."""
    ctl.reset(z_m=z_ref)
    hover = ctl.gains.MPC_THR_HOVER
    return np.array([ctl.step(z_m=z_ref - float(ek), z_ref_m=z_ref) for ek in e]) - hover


@pytest.mark.parametrize("d_gain", [0.0, 0.3])
def test_baseline_streaming_equals_lti(d_gain: float) -> None:
    """Unsaturated streaming output equals lti().simulate (lfilter) to 1e-9."""
    ctl = AltitudeController(AltitudeGains(MPC_Z_VEL_D_ACC=d_gain), dt_s=DT)
    t = np.arange(800) * DT
    e = 0.02 * np.sin(2 * np.pi * 0.7 * t) + 1e-3 * np.random.default_rng(0).standard_normal(800)
    y = _stream(ctl, e)
    assert not ctl.saturated
    c = ctl.lti()
    assert_allclose(y, c.simulate(e), atol=1e-9)
    # independent reference: lfilter on the TF coefficients
    assert_allclose(y, scipy.signal.lfilter(c.num, c.den, e), atol=1e-9)


def test_baseline_lti_structure() -> None:
    """C has an integrator (pole at 1), the α pole, and its feedthrough is the P path."""
    g = AltitudeGains()
    c = AltitudeController(g, dt_s=DT).lti()
    poles = np.sort(np.real(c.poles()))
    alpha = np.exp(-2 * np.pi * g.vel_lp_hz * DT)
    assert_allclose(poles, np.sort([alpha, 1.0]), atol=1e-9)
    # D = hover/g · (P_vel·(Z_P − (1−α)(−1)/dt))  — v̂ responds to e(k) directly
    d_expected = g.MPC_THR_HOVER / GRAVITY_M_S2 * g.MPC_Z_VEL_P_ACC * (g.MPC_Z_P + (1 - alpha) / DT)
    assert c.num[0] == pytest.approx(d_expected, rel=1e-12)


def test_baseline_hover_and_bumpless_reset() -> None:
    """Zero error gives hover thrust; reset(thrust_norm=x) makes the first output x."""
    ctl = AltitudeController(AltitudeGains(MPC_THR_HOVER=0.42), dt_s=DT)
    ctl.reset(z_m=1.0)
    assert ctl.step(1.0, 1.0) == pytest.approx(0.42)
    ctl.reset(z_m=1.0, thrust_norm=0.55)
    assert ctl.step(1.0, 1.0) == pytest.approx(0.55)


def test_baseline_velocity_setpoint_clamped() -> None:
    """Large position errors saturate v_sp at MPC_Z_VEL_MAX_UP / −MPC_Z_VEL_MAX_DN."""
    g = AltitudeGains(MPC_Z_VEL_P_ACC=0.5, MPC_Z_VEL_I_ACC=0.0)
    ctl = AltitudeController(g, dt_s=DT)

    def first(err: float) -> float:
        ctl.reset(z_m=0.0)
        return ctl.step(0.0, err)

    k = g.MPC_THR_HOVER / GRAVITY_M_S2 * g.MPC_Z_VEL_P_ACC
    assert first(10.0) == pytest.approx(g.MPC_THR_HOVER + k * g.MPC_Z_VEL_MAX_UP)
    assert first(-10.0) == pytest.approx(g.MPC_THR_HOVER - k * g.MPC_Z_VEL_MAX_DN)


def test_baseline_thrust_limits_and_anti_windup() -> None:
    """Thrust stays in [THR_MIN, THR_MAX]; the integrator freezes while pushing into a limit."""
    g = AltitudeGains()
    ctl = AltitudeController(g, dt_s=DT)
    ctl.reset(z_m=0.0)
    out = [ctl.step(0.0, 5.0) for _ in range(300)]  # 5 m below the setpoint, not moving
    assert max(out) == g.MPC_THR_MAX
    assert ctl.saturated
    integ = ctl._integral
    out2 = [ctl.step(0.0, 5.0) for _ in range(300)]
    assert ctl._integral == integ  # frozen: conditional integration
    assert min(out + out2) >= g.MPC_THR_MIN
    ctl.reset(z_m=10.0, v_m_s=3.0)  # above the setpoint and climbing at 3 m/s
    assert ctl.step(10.0, 0.0) == g.MPC_THR_MIN


def test_baseline_closed_loop_with_double_integrator_stable() -> None:
    """C closes a stable loop around ZOH(g/hover · 1/s²) (feedback poles inside the circle)."""
    g = AltitudeGains()
    kp = GRAVITY_M_S2 / g.MPC_THR_HOVER
    num, den, _ = scipy.signal.cont2discrete(([kp], [1.0, 0.0, 0.0]), DT, method="zoh")
    p = DiscreteTF(np.ravel(num), den, DT)
    loop = AltitudeController(g, dt_s=DT).lti().series(p).feedback(1.0)
    assert loop.is_stable()
    assert loop.dcgain() == pytest.approx(1.0, rel=1e-6)


def test_baseline_gains_model_forbids_unknown_names() -> None:
    """The gains model rejects unknown parameter names and out-of-range values."""
    with pytest.raises(pydantic.ValidationError):
        AltitudeGains(MPC_Z_PP=1.0)  # type: ignore[call-arg]
    with pytest.raises(pydantic.ValidationError):
        AltitudeGains(MPC_THR_HOVER=1.5)
