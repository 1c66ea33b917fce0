"""Tests for companion.control.analysis (section 2.3 checks)."""

from __future__ import annotations

import json
import math
from importlib import resources

import control
import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from companion.control.analysis import (
    characteristic_polynomial,
    check_design,
    cutoff_hz,
    small_gain_H,
)
from companion.control.augment import build_F
from companion.control.baseline import AltitudeController, AltitudeGains
from companion.control.dob import stable_inverse
from companion.control.lti import DiscreteTF

DT = 0.01


def _tf(key: str) -> DiscreteTF:
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())[key]
    return DiscreteTF.from_z_inverse(e["num"], e["den"], DT)


def _thrust() -> DiscreteTF:
    # reference: scipy ZOH of 19.6/(s²(0.05 s + 1))
    num, den, _ = scipy.signal.cont2discrete(([19.6], [0.05, 1.0, 0.0, 0.0]), DT, method="zoh")
    return DiscreteTF(np.ravel(num), den, DT)


def test_analysis_char_roots_equal_closed_loop_eigenvalues() -> None:
    """Roots of eq. (7)'s characteristic polynomial equal eig(A_F) of the interconnection."""
    p = _thrust()
    inv = stable_inverse(p, _tf("Q"))
    c = AltitudeController(AltitudeGains(), dt_s=DT).lti()
    roots = np.roots(characteristic_polynomial(p, c, inv.m, inv.q))
    eig = np.linalg.eigvals(build_F(p, inv.m, inv.q, c).A)  # independent: state-space loop
    assert_allclose(np.sort_complex(roots), np.sort_complex(eig), atol=1e-6)


def test_analysis_paper_nominal() -> None:
    """Paper preset, C = 0: minimum phase, stable, ‖H‖∞ = ‖Q‖∞ = Q(1) (H = −Q)."""
    p, q = _tf("P_hat"), _tf("Q")
    inv = stable_inverse(p, q)
    r = check_design(p, None, inv.m, q, inverse_actions=inv.actions)
    assert r.minimum_phase
    assert r.nominal_stable
    assert r.original_stable
    assert r.m_stable
    assert r.h_inf_norm == pytest.approx(0.4425 / (1 - 0.3679), rel=1e-9)  # |Q| peaks at DC
    assert r.small_gain_ok  # 0.70 · 1 < 1
    # with C = 0 and M = Q/P̂ the loop roots are the poles of P̂, M and Q (eq. 9, Δ = 0)
    expected = np.concatenate([p.poles(), inv.m.poles(), q.poles()])
    assert_allclose(
        np.sort_complex(np.array(r.nominal_roots)), np.sort_complex(expected), atol=1e-6
    )
    json.dumps(r.to_dict())


def test_analysis_perturbed_plant_destabilises() -> None:
    """P = −P̂ (Δ = −2): 1 − Q + PM = 1 − 2Q has its root at 0.3679 + 2·0.4425 > 1."""
    p, q = _tf("P_hat"), _tf("Q")
    m = stable_inverse(p, q).m
    neg = DiscreteTF(-p.num, p.den, DT)
    near = DiscreteTF(1.05 * p.num, p.den, DT)
    r = check_design(p, None, m, q, perturbed={"neg": neg, "near": near}, delta_bound=2.0)
    bad, ok = r.perturbed
    assert not bad.stable
    assert max(abs(np.array(bad.roots))) == pytest.approx(0.3679 + 2 * 0.4425, abs=1e-6)
    assert bad.delta_peak == pytest.approx(2.0, abs=1e-9)
    assert not bad.small_gain_ok
    assert not r.small_gain_ok
    assert ok.stable
    assert ok.small_gain_ok
    assert ok.delta_peak == pytest.approx(0.05, abs=1e-9)
    assert ok.delta_q_peak == pytest.approx(0.05 * q.dcgain(), rel=1e-6)


def test_analysis_H_matches_control() -> None:
    """H = −(Q + CP̂)(1 + CP̂)⁻¹ matches the python-control construction; its norm too."""
    p, q = _thrust(), _tf("Q")
    c = AltitudeController(AltitudeGains(), dt_s=DT).lti()
    # reference: python-control in state space (its tf arithmetic on these 6th-order
    # polynomials with poles at z = 1 loses ~30 % accuracy near DC, so ss is used)
    cp = control.series(control.ss(p.to_control()), control.ss(c.to_control()))
    ref = -control.parallel(control.ss(q.to_control()), cp) * control.feedback(1, cp)
    w = np.linspace(0.05, math.pi / DT, 300)
    H = small_gain_H(p, c, q)
    assert_allclose(H.freqresp(w), [ref(np.exp(1j * wk * DT)) for wk in w], rtol=1e-6)
    r = check_design(p, c, stable_inverse(p, q).m, q)
    assert r.h_inf_norm == pytest.approx(H.hinf_norm(), rel=1e-12)
    assert not r.minimum_phase  # the ZOH sampling zero near −3.7
    assert r.original_stable
    assert r.nominal_stable


def test_analysis_q_cutoff_analytic() -> None:
    """Q = b/(z − a): |Q|² halves from DC where cos ωT = (1 + a² − 2(1 − a)²)/(2a)."""
    a = 0.3679
    w = math.acos((1 + a * a - 2 * (1 - a) ** 2) / (2 * a)) / DT
    half_power_db = -10 * math.log10(2.0)
    assert cutoff_hz(_tf("Q"), db=half_power_db) == pytest.approx(w / (2 * math.pi), rel=1e-6)
    # |Q| ≤ Q(1) = 0.70 < 1/√2 everywhere: an absolute −3 dB point is already at DC
    assert cutoff_hz(_tf("Q"), relative_to_dc=False) == 0.0
