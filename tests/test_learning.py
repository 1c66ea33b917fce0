"""Learning-filter designs (paper / weighted / lifted) on the paper preset."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.augment import learning_path
from companion.control.learning import design_learning_filter, lifted_norms, toeplitz_impulse
from companion.control.preset import paper_preset


def test_learning_paper_method_returns_trivial_filter() -> None:
    """Problem (27) as stated: γ ≈ 1 and ‖T‖∞ ≈ 1 because T(∞) = D_T = 1; L ≈ 0."""
    pre = paper_preset()
    des = design_learning_filter("paper", pre.F, dt_s=pre.dt_s)
    assert des.gamma == pytest.approx(1.0, abs=1e-3)
    assert des.hinf_norm_T is not None
    assert des.hinf_norm_T == pytest.approx(1.0, abs=0.01)
    assert des.filter is not None
    assert des.filter.hinf_norm() < 0.05
    assert des.hinf_norm_1_plus_GL == pytest.approx(des.hinf_norm_T, rel=1e-6)


def test_learning_weighted_filter_inverts_p_hat_at_low_frequency() -> None:
    """Weighted design: T small at low frequency, L ≈ −P̂⁻¹ there (like the paper's Fig. 10)."""
    pre = paper_preset()
    des = design_learning_filter("weighted", pre.F, dt_s=pre.dt_s)
    assert des.filter is not None
    assert des.extra["T_stable"]
    w = 2 * np.pi * np.array([0.05, 0.5])
    L = des.filter.freqresp(w)
    p_inv = 1.0 / pre.p_hat.freqresp(w)
    np.testing.assert_allclose(np.abs(L), np.abs(p_inv), rtol=0.15)
    assert np.all(np.real(L * pre.p_hat.freqresp(w)) < -0.7)  # P̂L ≈ −1
    assert des.hinf_norm_1_plus_GL == pytest.approx(des.hinf_norm_T, rel=1e-6)
    assert des.extra["hinf_norm_weighted"] <= des.extra["gamma_design"] * 1.01
    assert des.gamma < 0.2


def test_learning_lifted_matches_direct_least_squares() -> None:
    """Lifted d_l equals numpy lstsq on the stacked problem [G; √ρ I] d = [−e_p; 0]."""
    pre = paper_preset()
    n, rho = 120, 1e-2
    des = design_learning_filter("lifted", pre.F, dt_s=pre.dt_s, horizon=n, rho=rho)
    e_p = np.sin(np.linspace(0, 6, n)) * np.exp(-np.linspace(0, 3, n))
    G = toeplitz_impulse(learning_path(pre.F), n)
    ref = np.linalg.lstsq(
        np.vstack([G, np.sqrt(rho) * np.eye(n)]), np.concatenate([-e_p, np.zeros(n)]), rcond=None
    )[0]
    np.testing.assert_allclose(des.learning_signal(e_p), ref, rtol=1e-7, atol=1e-9)
    e_a = e_p + G @ des.learning_signal(e_p)
    assert np.linalg.norm(e_a) < 0.2 * np.linalg.norm(e_p)


def test_learning_lifted_norm_is_one_and_cross_checked() -> None:
    """Lifted T has ‖T‖₂ = 1 (first sample untouchable); eigen and SVD routes agree."""
    pre = paper_preset()
    des = design_learning_filter("lifted", pre.F, dt_s=pre.dt_s, horizon=150, smooth=1e-3)
    assert des.gamma == pytest.approx(1.0, abs=1e-9)
    assert des._G is not None
    assert des._cho is not None
    T = np.eye(150) + des._G @ np.column_stack([des.learning_signal(col) for col in np.eye(150)])
    assert np.linalg.norm(T, 2) == pytest.approx(des.gamma, rel=1e-8)
    assert lifted_norms(des._G, des._cho)[1] < 0.5


def test_learning_lifted_770_samples_covers_the_window() -> None:
    """The lifted design spans the whole 7.7 s record (770 samples) and returns one d_l per sample.

    Its speed (target ≤ 0.5 s) is measured by benchmarks/bench_design.py, not asserted here.
    """
    pre = paper_preset()
    des = design_learning_filter("lifted", pre.F, dt_s=pre.dt_s, norms=False)
    d_l = des.learning_signal(np.ones(770))
    assert des.horizon == 770
    assert d_l.shape == (770,)
    assert np.all(np.isfinite(d_l))


def test_learning_rejects_unknown_method() -> None:
    """An unknown method name is a DesignError."""
    from companion.errors import DesignError

    with pytest.raises(DesignError):
        design_learning_filter("magic", paper_preset().F, dt_s=0.01)  # type: ignore[arg-type]
