"""Discrete H∞ synthesis by LMIs (companion.control.lmi), checked against independent norms."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from companion.control.augment import build_T
from companion.control.learning import low_pass_weight, weighted_plant
from companion.control.lmi import LftPlant, closed_loop, hinf_norm_grid, hinf_synthesize
from companion.control.lti import DiscreteSS
from companion.control.preset import paper_preset


def test_lmi_hinf_norm_grid_matches_scipy_freqresp() -> None:
    """Grid H∞ of a resonant 2nd-order system equals a dense scipy.signal.dfreqresp peak."""
    # Reference: scipy.signal.dfreqresp on 200 001 points, peak of |H|.
    num, den = [0.1, 0.05], [1.0, -1.6, 0.9]
    A, B, C, D = scipy.signal.tf2ss(num, den)
    _, h = scipy.signal.dfreqresp((num, den, 1.0), w=np.linspace(0, np.pi, 200_001))
    assert hinf_norm_grid(A, B, C, D) == pytest.approx(float(np.max(np.abs(h))), rel=1e-6)


def test_lmi_paper_problem_optimum_is_one_at_zero_filter() -> None:
    """Unweighted (27) on the paper's F: γ ≈ 1, ‖T‖∞ ≈ 1 and the rebuilt L is ≈ 0."""
    F = paper_preset().F
    res = hinf_synthesize(F)
    assert res.gamma_lmi == pytest.approx(1.0, abs=1e-3)
    assert res.closed_loop_stable
    assert 1.0 - 1e-6 <= res.hinf_norm_cl <= 1.01
    L = DiscreteSS(res.A_K, res.B_K, res.C_K, res.D_K, F.dt_s)
    assert L.hinf_norm() < 0.05
    # Independent route: T = F ⋆ L built by H1's build_T, its own grid norm.
    assert build_T(F, L).hinf_norm() == pytest.approx(res.hinf_norm_cl, rel=1e-6)


def test_lmi_weighted_achieved_norm_within_gamma() -> None:
    """Weighted design: grid ‖T_zw‖∞ ≤ γ_design (1 % slack) and ≥ the LMI lower bound."""
    F = paper_preset().F
    P = weighted_plant(F, low_pass_weight(1.0, F.dt_s), 0.05)
    res = hinf_synthesize(P)
    Acl, Bcl, Ccl, Dcl = closed_loop(LftPlant.of(P), res.A_K, res.B_K, res.C_K, res.D_K)
    norm = hinf_norm_grid(Acl, Bcl, Ccl, Dcl)
    assert res.closed_loop_stable
    assert res.gamma_lmi * (1 - 1e-3) <= norm <= res.gamma_design * 1.01
    assert res.gamma_lmi < 0.2  # far below the unweighted bound of 1


def test_lmi_state_feedback_like_problem_against_dare() -> None:
    """Scalar plant, y = x: the LMI γ* is not above the γ of a DARE-based LQ gain's closed loop."""
    # Reference: any stabilising gain gives an upper bound; K from scipy's DARE with Q=R=1.
    a, b = 1.2, 1.0
    P = LftPlant(
        A=np.array([[a]]),
        B1=np.array([[1.0]]),
        B2=np.array([[b]]),
        C1=np.array([[1.0], [0.0]]),
        C2=np.array([[1.0]]),
        D11=np.zeros((2, 1)),
        D12=np.array([[0.0], [1.0]]),
        D21=np.array([[0.0]]),
        D22=np.zeros((1, 1)),
    )
    Xr = scipy.linalg.solve_discrete_are(np.array([[a]]), np.array([[b]]), np.eye(1), np.eye(1))
    K = -float(b * Xr[0, 0] * a / (1 + b * Xr[0, 0] * b))
    Acl, Bcl, Ccl, Dcl = closed_loop(
        P, np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[K]])
    )
    upper = hinf_norm_grid(Acl, Bcl, Ccl, Dcl)
    res = hinf_synthesize(P)
    assert res.closed_loop_stable
    assert res.gamma_lmi <= upper * (1 + 1e-6)
    assert res.hinf_norm_cl <= res.gamma_design * 1.01
