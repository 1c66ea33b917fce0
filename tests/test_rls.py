"""RLS / ARX identification: recover P̂ from noisy data; RLS equals batch least squares."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.rls import arx_regressors, fit_arx, nrmse, select_order, vaf

A_TRUE = [-1.408, 0.4215]
B_TRUE = [0.4958, -0.4827]


def _data(n: int, noise: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = (
            -A_TRUE[0] * y[k - 1]
            - A_TRUE[1] * y[k - 2]
            + B_TRUE[0] * u[k - 1]
            + B_TRUE[1] * u[k - 2]
        )
    return u, y + noise * rng.standard_normal(n)


def test_rls_recovers_paper_p_hat_from_noisy_data() -> None:
    """Equation-error noise (σ = 0.01 on the ARX equation) → params within 0.01, VAF > 95 %."""
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.standard_normal(n)
    e = 0.01 * rng.standard_normal(n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = (
            -A_TRUE[0] * y[k - 1]
            - A_TRUE[1] * y[k - 2]
            + B_TRUE[0] * u[k - 1]
            + B_TRUE[1] * u[k - 2]
            + e[k]
        )
    split = 2000
    m = fit_arx(u[:split], y[:split], 2, 2, 1)
    np.testing.assert_allclose(m.a, A_TRUE, atol=0.01)
    np.testing.assert_allclose(m.b, B_TRUE, atol=0.01)
    sim = m.simulate(u)
    assert vaf(y[split:], sim[split:]) > 95.0
    assert m.to_tf(0.01).dcgain() == pytest.approx(0.9704, rel=0.05)


def test_rls_equals_batch_least_squares() -> None:
    """λ = 1 RLS final θ equals numpy.linalg.lstsq on the same regressors (rel 1e-6)."""
    u, y = _data(800, 0.05)
    m = fit_arx(u, y, 2, 3, 1)
    Phi, t = arx_regressors(u, y, 2, 3, 1)
    theta = np.linalg.lstsq(Phi, t, rcond=None)[0]
    np.testing.assert_allclose(np.concatenate([m.a, m.b]), theta, rtol=1e-6, atol=1e-8)


def test_rls_forgetting_tracks_a_gain_change() -> None:
    """With λ = 0.98 the estimate follows a step change of b; with λ = 1 it lags."""
    rng = np.random.default_rng(5)
    n = 2000
    u = rng.standard_normal(n)
    b = np.where(np.arange(n) < n // 2, 0.5, 1.0)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.8 * y[k - 1] + b[k] * u[k - 1]
    fast = fit_arx(u, y, 1, 1, 1, forgetting=0.98)
    slow = fit_arx(u, y, 1, 1, 1, forgetting=1.0)
    assert fast.b[0] == pytest.approx(1.0, abs=0.01)
    assert abs(slow.b[0] - 1.0) > 0.1


def test_rls_select_order_prefers_true_order() -> None:
    """Hold-out VAF picks (2, 2, 1) for a resonant 2nd-order system (poles 0.8 ± 0.51j).

    (For the paper's P̂ itself a 1st-order model ties within 0.1 VAF points — its zero 0.9736
    nearly cancels its pole 0.9762 — so the tie rule rightly picks the smaller model.)
    """
    rng = np.random.default_rng(7)
    n = 2000
    u = rng.standard_normal(n)
    e = 0.02 * rng.standard_normal(n)  # equation error: ARX is the true structure
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.6 * y[k - 1] - 0.9 * y[k - 2] + 0.1 * u[k - 1] + 0.05 * u[k - 2] + e[k]
    choice = select_order(u, y, [(1, 1, 1), (2, 2, 1), (3, 3, 1), (2, 2, 0)], 0.3)
    assert choice.order == (2, 2, 1)
    assert choice.holdout_vaf[(2, 2, 1)] > 95.0
    assert choice.holdout_vaf[(1, 1, 1)] < choice.holdout_vaf[(2, 2, 1)] - 1.0


def test_rls_metrics_reference_values() -> None:
    """VAF and NRMSE on a hand-computed case: y = [1,2,3,4], ŷ = y + [0.1,−0.1,0.1,−0.1]."""
    y = np.array([1.0, 2.0, 3.0, 4.0])
    yh = y + np.array([0.1, -0.1, 0.1, -0.1])
    # var(err) = 0.01, var(y) = 1.25 → VAF = 99.2 %; ‖err‖ = 0.2, ‖y − ȳ‖ = √5.
    assert vaf(y, yh) == pytest.approx(99.2)
    assert nrmse(y, yh) == pytest.approx(0.2 / np.sqrt(5.0))
