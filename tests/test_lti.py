"""Tests for companion.control.lti against scipy.signal and python-control."""

from __future__ import annotations

import json
from importlib import resources

import control
import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from companion.control.lti import DiscreteSS, DiscreteTF, check_ss_shapes

DT = 0.01


def _eq34() -> dict[str, dict[str, list[float]]]:
    text = resources.files("companion").joinpath("data/eq34.json").read_text()
    data: dict[str, dict[str, list[float]]] = json.loads(text)
    return data


def _tf(key: str) -> DiscreteTF:
    e = _eq34()[key]
    return DiscreteTF.from_z_inverse(e["num"], e["den"], DT)


def _rand_ss(n: int, seed: int, m: int = 1, p: int = 1) -> DiscreteSS:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    return DiscreteSS(
        A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m)), DT
    )


def _grid() -> np.ndarray:
    return np.linspace(0.0, np.pi / DT, 301)


def _ctl_freq(sys: object, w: np.ndarray) -> np.ndarray:
    # reference: python-control evaluates the system at z = e^{jωT}
    return np.array([sys(np.exp(1j * wk * DT)) for wk in w])  # type: ignore[operator]


def test_lti_step_matches_lfilter() -> None:
    """Streaming TF step equals scipy.signal.lfilter on the eq. (34) z⁻¹ coefficients."""
    e = _eq34()["P_hat"]
    u = np.random.default_rng(0).standard_normal(500)
    ref = scipy.signal.lfilter(e["num"], e["den"], u)  # lfilter uses z⁻¹ coefficients natively
    p = _tf("P_hat")
    assert_allclose([p.step(float(x)) for x in u], ref, atol=1e-12)
    assert_allclose(p.simulate(u), ref, atol=1e-12)


def test_lti_ss_step_matches_dlsim() -> None:
    """Streaming SS step equals scipy.signal.dlsim for a random stable 4-state system."""
    g = _rand_ss(4, 1)
    u = np.random.default_rng(2).standard_normal(300)
    _, ref, _ = scipy.signal.dlsim((g.A, g.B, g.C, g.D, DT), u)
    assert_allclose([g.step(float(x)) for x in u], ref[:, 0], atol=1e-12)


def test_lti_output_update_equals_step() -> None:
    """output()+update() reproduce step() for strictly proper TF and SS blocks."""
    u = np.random.default_rng(3).standard_normal(100)
    for blk in (_tf("Q"), _tf("P_hat").to_ss()):
        ref = blk.to_tf().simulate(u)
        got = []
        for x in u:
            got.append(blk.output())
            blk.update(float(x))
        assert_allclose(got, ref, atol=1e-12)
    with pytest.raises(ValueError):
        _tf("L").output()


def test_lti_reset_steady_state_holds_equilibrium() -> None:
    """After reset_steady_state(u0) a constant input u0 gives constant output dcgain·u0."""
    for blk in (_tf("P_hat"), _tf("L"), _rand_ss(3, 4)):
        blk.reset_steady_state(2.5)
        y = [blk.step(2.5) for _ in range(50)]
        assert_allclose(y, blk.dcgain() * 2.5, rtol=1e-10)
    integ = DiscreteTF([1.0], [1.0, -1.0], DT)
    with pytest.raises(ValueError):
        integ.reset_steady_state(1.0)


def test_lti_simulate_continues_from_state() -> None:
    """simulate(u, x0=state) continues the streaming response (TF: lfilter zi; SS: dlsim x0)."""
    u = np.random.default_rng(5).standard_normal(60)
    for blk in (_tf("L"), _rand_ss(3, 6)):
        for x in u[:30]:
            blk.step(float(x))
        cont = blk.simulate(u[30:], x0=blk.state)
        assert_allclose(cont, [blk.step(float(x)) for x in u[30:]], atol=1e-12)


def test_lti_composition_matches_control() -> None:
    """series/parallel/feedback (TF·TF and SS·TF) match control.series/parallel/feedback."""
    w = _grid()
    p, lf, g = _tf("P_hat"), _tf("L"), _rand_ss(3, 7)
    cp, cl, cg = p.to_control(), lf.to_control(), g.to_control()
    cases = [
        (p.series(lf), control.series(cp, cl)),
        (g.series(p), control.series(cg, cp)),
        (p.parallel(g), control.parallel(cp, cg)),
        (lf.parallel(p), control.parallel(cl, cp)),
        (p.feedback(lf), control.feedback(cp, cl, sign=-1)),
        (g.feedback(lf, sign=1), control.feedback(cg, cl, sign=1)),
        (lf.feedback(g), control.feedback(cl, cg, sign=-1)),
        (p.feedback(2.0), control.feedback(cp, 2.0)),
    ]
    for ours, ref in cases:
        assert_allclose(ours.freqresp(w), _ctl_freq(ref, w), rtol=1e-8, atol=1e-10)
    # time domain too: reference control.forced_response
    u = np.random.default_rng(8).standard_normal(200)
    fb = p.feedback(lf)
    ref_t = control.forced_response(control.feedback(cp, cl), T=np.arange(200) * DT, U=u)
    assert_allclose(fb.simulate(u), np.ravel(ref_t.outputs), atol=1e-9)


def test_lti_mimo_series_matches_control() -> None:
    """2×2 SS series and feedback match python-control's frequency response."""
    a, b = _rand_ss(3, 9, m=2, p=2), _rand_ss(2, 10, m=2, p=2)
    w = _grid()[:50]
    for ours, ref in (
        (a.series(b), control.series(a.to_control(), b.to_control())),
        (a.feedback(b), control.feedback(a.to_control(), b.to_control())),
    ):
        ref_h = np.array([ref(np.exp(1j * wk * DT)) for wk in w])
        assert_allclose(ours.freqresp(w), ref_h, rtol=1e-8, atol=1e-10)


def test_lti_freqresp_tf_and_ss_agree_with_control() -> None:
    """freqresp of TF and its SS form equals python-control's evaluation."""
    w = _grid()
    lf = _tf("L")
    ref = _ctl_freq(lf.to_control(), w)
    assert_allclose(lf.freqresp(w), ref, rtol=1e-10)
    assert_allclose(lf.to_ss().freqresp(w), ref, rtol=1e-8)


def test_lti_hinf_matches_dense_grid() -> None:
    """hinf_norm equals the peak of scipy.signal.freqz on 2**20 points (sharp peak too)."""
    r, th = 0.999, 0.3  # lightly damped resonance: peak width ~1e-3 rad/sample
    den = np.real(np.poly([r * np.exp(1j * th), r * np.exp(-1j * th)]))
    sharp = DiscreteTF([0.0, 0.0, 0.01], den, DT)
    for sys in (_tf("L"), _tf("Q"), sharp, _rand_ss(4, 11)):
        tf_ = sys.to_tf()
        _, h = scipy.signal.freqz(tf_.num, tf_.den, worN=2**20)
        ref = float(np.max(np.abs(h)))
        got = sys.hinf_norm()
        assert ref * (1 - 1e-9) <= got <= ref * (1 + 1e-6)
    assert _tf("P_hat").feedback(-10.0).hinf_norm() == np.inf  # unstable → inf


def test_lti_poles_zeros_dcgain_match_control() -> None:
    """poles, zeros, dcgain match control.poles/zeros/dcgain."""
    for sys in (_tf("P_hat"), _tf("L"), _tf("P_hat").to_ss()):
        c = sys.to_control()
        assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(control.poles(c)), atol=1e-9)
        assert_allclose(np.sort_complex(sys.zeros()), np.sort_complex(control.zeros(c)), atol=1e-7)
        assert sys.dcgain() == pytest.approx(float(np.real(control.dcgain(c))), rel=1e-9)
        assert sys.is_stable()


def test_lti_minreal_cancels_pair() -> None:
    """minreal removes an exact pole/zero pair like control.minreal; response unchanged."""
    g = _tf("P_hat").series(DiscreteTF([1.0, -0.5], [1.0, -0.5], DT))
    red = g.minreal()
    ref = control.minreal(g.to_control(), verbose=False)
    assert red.to_tf().den.size - 1 == 2
    assert_allclose(red.freqresp(_grid()), _ctl_freq(ref, _grid()), rtol=1e-8)


def test_lti_conversions_roundtrip() -> None:
    """to_ss → to_tf returns the same coefficients."""
    lf = _tf("L")
    back = lf.to_ss().to_tf()
    assert_allclose(back.num, lf.num, atol=1e-12)
    assert_allclose(back.den, lf.den, atol=1e-12)


def test_lti_check_ss_shapes_names_matrix() -> None:
    """The shape helper names the offending matrix."""
    with pytest.raises(ValueError, match="B has shape"):
        check_ss_shapes(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), [[0.0]])
    with pytest.raises(ValueError, match="D has shape"):
        DiscreteSS(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((2, 2)), DT)
    with pytest.raises(ValueError, match="A has shape"):
        check_ss_shapes(np.ones((2, 3)), np.ones((2, 1)), np.ones((1, 2)), [[0.0]])


def test_lti_printed_M_is_improper() -> None:
    """eq. (34)'s printed M is P̂⁻¹: numerator degree exceeds denominator degree (non-causal)."""
    e = _eq34()["M"]
    with pytest.raises(ValueError, match="improper"):
        DiscreteTF.from_z_inverse(e["num"], e["den"], DT)


def test_lti_printed_T_is_unstable() -> None:
    """The order-reduced T printed in eq. (34) has a pole outside the unit circle."""
    t = _tf("T")
    assert max(abs(t.poles())) > 1.0
    assert not t.is_stable()


def test_lti_static_gain_block() -> None:
    """A zero-order block is a pure gain in step, simulate and to_ss."""
    k = DiscreteTF([3.0], [2.0], DT)
    assert k.step(2.0) == 3.0
    assert_allclose(k.simulate([1.0, 2.0]), [1.5, 3.0])
    assert k.to_ss().step(2.0) == 3.0
