"""Tests for companion.control.dob (stable inverse, standard and hybrid DOB)."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from companion.control.augment import simulate_actual_system, simulate_simulated_system
from companion.control.dob import DobLimits, HybridDOB, StandardDOB, stable_inverse
from companion.control.lti import DiscreteTF
from companion.errors import DesignError

DT = 0.01


def _tf(key: str) -> DiscreteTF:
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())[key]
    return DiscreteTF.from_z_inverse(e["num"], e["den"], DT)


def _thrust_plant(tau_s: float = 0.1, gain: float = 19.6) -> DiscreteTF:
    # reference: scipy ZOH discretisation of gain/(s²(τs+1)) (thrust deviation → altitude)
    num, den, _ = scipy.signal.cont2discrete(([gain], [tau_s, 1.0, 0.0, 0.0]), DT, method="zoh")
    return DiscreteTF(np.ravel(num), den, DT)


def _grid() -> np.ndarray:
    # from 0.1 rad/s: below that, evaluating the double pole at z = 1 loses ~1e-5 relative
    return np.linspace(0.1, np.pi / DT, 400)


def _run_loop(
    dob: StandardDOB, p: DiscreteTF, d: np.ndarray, c: DiscreteTF | None = None
) -> tuple[np.ndarray, list[float]]:
    """Streaming closed loop: z = P{u_a2 + d}, u_a1 = C{−z} (C = 0 if None)."""
    z_out, dh = [], []
    for dk in d:
        z = p.output()
        u1 = c.step(-z) if c is not None else 0.0
        s = dob.step(z, u1)
        p.update(s.u_a2 + float(dk))
        z_out.append(z)
        dh.append(s.d_hat_o)
    return np.array(z_out), dh


def test_dob_stable_inverse_paper_is_exact() -> None:
    """For the eq. (34) P̂ (minimum phase), M·P̂ equals Q on the unit circle."""
    p, q = _tf("P_hat"), _tf("Q")
    inv = stable_inverse(p, q)
    assert inv.m.is_stable()
    assert "exact inverse" in inv.actions[0]
    assert_allclose(inv.m.freqresp(_grid()) * p.freqresp(_grid()), q.freqresp(_grid()), rtol=1e-9)
    assert inv.m.relative_degree == 0  # biproper: D_M ≠ 0


def test_dob_thrust_plant_sampling_zeros_reflected() -> None:
    """ZOH 1/(s²(τs+1)) has sampling zeros near −0.27 and −3.7; the inverse reflects −3.7."""
    p, q = _thrust_plant(), _tf("Q")
    zs = np.sort(np.real(p.zeros()))
    assert zs[0] == pytest.approx(-3.7, abs=0.1)
    assert zs[1] == pytest.approx(-0.27, abs=0.02)
    inv = stable_inverse(p, q)
    assert any("reflected zero" in a for a in inv.actions)
    assert inv.m.is_stable()
    assert inv.m.relative_degree >= 0
    # a reflected real zero is all-pass with the DC correction: |M P̂| = |Q| everywhere
    w = _grid()
    assert_allclose(np.abs(inv.m.freqresp(w) * p.freqresp(w)), np.abs(q.freqresp(w)), rtol=1e-6)
    # and the approximate model keeps P̂'s low-frequency behaviour
    lo = np.array([1e-3])
    assert abs(inv.p_hat_approx.freqresp(lo)[0] / p.freqresp(lo)[0]) == pytest.approx(1, 1e-4)


def test_dob_drop_zero_adds_delay_for_properness() -> None:
    """Dropping the outside zero raises P̂ₐ's relative degree; Q gets a z⁻¹ and M = Q·P̂ₐ⁻¹."""
    p, q = _thrust_plant(), _tf("Q")
    inv = stable_inverse(p, q, zero_method="drop")
    assert any("dropped zero" in a for a in inv.actions)
    assert any("delay z^-1" in a for a in inv.actions)
    assert inv.q.relative_degree == 2
    w = _grid()
    assert_allclose(inv.m.freqresp(w) * inv.p_hat_approx.freqresp(w), inv.q.freqresp(w), rtol=1e-7)
    # Q's frequency response is the old one times e^{-jωT}
    assert_allclose(inv.q.freqresp(w), q.freqresp(w) * np.exp(-1j * w * DT), rtol=1e-9)


def test_dob_properness_by_poles() -> None:
    """With properness='poles' Q gets unit-DC-gain poles instead of a delay."""
    p = DiscreteTF([1.0], np.poly([0.5, 0.6]), DT)  # relative degree 2
    q = _tf("Q")
    inv = stable_inverse(p, q, properness="poles", extra_pole=0.2)
    assert any("pole(s) at 0.2" in a for a in inv.actions)
    assert inv.q.dcgain() == pytest.approx(q.dcgain(), rel=1e-12)
    assert min(np.real(inv.q.poles())) == pytest.approx(0.2, abs=1e-9)
    assert inv.m.relative_degree == 0


def test_dob_near_unit_circle_zero_dropped() -> None:
    """A zero at 0.995 (inside but within the margin) is dropped, P̂(1) kept."""
    p = DiscreteTF([1.0, -0.995], np.poly([0.5, 0.6]), DT)
    inv = stable_inverse(p, _tf("Q"))
    assert any("near/on" in a for a in inv.actions)
    assert inv.p_hat_approx.dcgain() == pytest.approx(p.dcgain(), rel=1e-12)
    with pytest.raises(DesignError):
        stable_inverse(DiscreteTF([1.0, -1.0], np.poly([0.5, 0.6]), DT), _tf("Q"))


def test_dob_nominal_estimate_equals_q_of_d() -> None:
    """With P = P̂, C = 0 the streaming DOB gives d̂_o = Q{d} (eq. 13), reference lfilter."""
    p, q = _tf("P_hat"), _tf("Q")
    dob = StandardDOB(m=stable_inverse(p, q).m, q=q)
    d = np.random.default_rng(0).standard_normal(400)
    _, dh = _run_loop(dob, p, d)
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())["Q"]
    assert_allclose(dh, scipy.signal.lfilter(e["num"], e["den"], d), atol=1e-9)


def test_dob_streaming_matches_simulated_system() -> None:
    """Streaming StandardDOB + P̂ + C equals augment.simulate_simulated_system (eq. 19)."""
    p, q = _thrust_plant(), _tf("Q")
    c = DiscreteTF([0.3, -0.25], [1.0, -0.9], DT)
    inv = stable_inverse(p, q)
    dob = StandardDOB(m=inv.m, q=inv.q)
    d = np.where(np.arange(300) > 20, -0.05, 0.0)
    z, dh = _run_loop(dob, p, d, c.to_tf())
    ref = simulate_simulated_system(p, c, inv.m, inv.q, d)
    assert_allclose(z, ref["z_p"], atol=1e-9)
    assert_allclose(dh, ref["d_hat_p"], atol=1e-9)


def test_dob_hybrid_matches_actual_system() -> None:
    """Streaming HybridDOB with d̂_l = L{e_p} equals simulate_actual_system (eq. 20)."""
    p, q, lf = _tf("P_hat"), _tf("Q"), _tf("L")
    inv = stable_inverse(p, q)
    d = np.where(np.arange(200) > 10, 0.2, 0.0)
    sim = simulate_simulated_system(p, None, inv.m, q, d)
    d_l = lf.simulate(sim["e_p"])
    dob = HybridDOB(m=inv.m, q=q)
    dob.load_learning_signal(d_l)
    dob.start_learning_signal()
    z, _ = _run_loop(dob, p, d)
    ref = simulate_actual_system(p, None, inv.m, q, d, d_l)
    assert_allclose(z, ref["z_a"], atol=1e-9)


def test_dob_hybrid_learning_signal_timing() -> None:
    """d̂_l is 0 before start, then plays sample 0, 1, ... and is 0 after the end."""
    dob = HybridDOB(m=DiscreteTF([0.0], [1.0], DT), q=_tf("Q"))
    dob.load_learning_signal(np.array([1.0, 2.0, 3.0]))
    assert [dob.step(0.0, 0.0).d_hat_l for _ in range(2)] == [0.0, 0.0]
    dob.start_learning_signal()
    samples = [dob.step(0.0, 0.0) for _ in range(5)]
    assert [s.d_hat_l for s in samples] == [1.0, 2.0, 3.0, 0.0, 0.0]
    for s in samples:
        assert s.d_hat_a == pytest.approx(s.d_hat_o + s.d_hat_l, abs=1e-15)
        assert s.u_a2 == pytest.approx(s.u_a1 - s.d_hat_a, abs=1e-15)
    assert not dob.learning_active


def test_dob_limits_magnitude_and_rate() -> None:
    """d̂_a respects |d̂_a| ≤ max_abs and |Δd̂_a| ≤ rate·dt; clipping sets `limited`."""
    lim = DobLimits(max_abs=0.5, max_rate_per_s=10.0)
    dob = HybridDOB(m=DiscreteTF([0.0], [1.0], DT), q=_tf("Q"), limits=lim)
    dob.load_learning_signal(np.concatenate([np.full(50, 2.0), np.zeros(5)]))
    dob.start_learning_signal()
    s = [dob.step(0.0, 0.0) for _ in range(55)]
    d = np.array([x.d_hat_a for x in s])
    assert np.max(np.abs(d)) <= 0.5 + 1e-15
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], d])))) <= 10.0 * DT + 1e-12
    assert s[0].limited
    assert s[0].d_hat_a == pytest.approx(0.1)
    assert s[49].limited
    assert s[49].d_hat_a == 0.5
    with pytest.raises(ValueError):
        DobLimits(max_abs=0.0)


def test_dob_reset_steady_state_no_transient_in_hover() -> None:
    """Thrust mode in hover (z = 1 m, u = 0): after reset_steady_state nothing moves."""
    p = _thrust_plant()
    inv = stable_inverse(p, _tf("Q"))
    dob = StandardDOB(m=inv.m, q=inv.q)
    d0 = dob.reset_steady_state(1.0, 0.0)
    assert abs(d0) < 1e-8
    s = [dob.step(1.0, 0.0) for _ in range(100)]
    assert max(abs(x.d_hat_a) for x in s) < 1e-8
    # position mode: the returned value is the first estimate M(1)·z0 − Q(1)·u0
    pp, q = _tf("P_hat"), _tf("Q")
    dob2 = StandardDOB(m=stable_inverse(pp, q).m, q=q)
    d0 = dob2.reset_steady_state(1.0, 1.0)
    assert dob2.step(1.0, 1.0).d_hat_o == pytest.approx(d0, abs=1e-12)
    assert d0 == pytest.approx(q.dcgain() * (1.0 / pp.dcgain() - 1.0), rel=1e-9)


def test_dob_rejects_biproper_q() -> None:
    """Q with feedthrough would make an algebraic loop: refused."""
    with pytest.raises(DesignError):
        StandardDOB(m=_tf("P_hat"), q=DiscreteTF([0.5, 0.1], [1.0, -0.3], DT))


def test_dob_printed_M_is_P_hat_inverse() -> None:
    """eq. (34)'s printed M has P̂'s numerator and denominator swapped (M·P̂ = 1, not Q)."""
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())
    assert e["M"]["num"] == e["P_hat"]["den"]
    assert e["M"]["den"] == e["P_hat"]["num"]
