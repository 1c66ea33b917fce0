"""Tests for companion.control.augment (eqs. 19–26)."""

from __future__ import annotations

import json
from collections.abc import Callable
from importlib import resources

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from companion.control.augment import (
    build_F,
    build_T,
    learning_path,
    simulate_actual_system,
    simulate_simulated_system,
)
from companion.control.baseline import AltitudeController, AltitudeGains
from companion.control.dob import stable_inverse
from companion.control.lti import DiscreteLTI, DiscreteTF, as_ss

DT = 0.01
Case = tuple[DiscreteLTI, DiscreteLTI, DiscreteLTI, DiscreteLTI | None]


def _tf(key: str) -> DiscreteTF:
    e = json.loads(resources.files("companion").joinpath("data/eq34.json").read_text())[key]
    return DiscreteTF.from_z_inverse(e["num"], e["den"], DT)


def _thrust_case() -> tuple[DiscreteTF, DiscreteTF, DiscreteTF, DiscreteLTI]:
    # reference plant: scipy ZOH of (g/hover)/(s²(τs+1)), τ = 0.05 s; C = the daemon's baseline
    num, den, _ = scipy.signal.cont2discrete(([19.6], [0.05, 1.0, 0.0, 0.0]), DT, method="zoh")
    p = DiscreteTF(np.ravel(num), den, DT)
    inv = stable_inverse(p, _tf("Q"))
    c = AltitudeController(AltitudeGains(), dt_s=DT).lti()
    return p, inv.m, inv.q, c


def _paper_case() -> tuple[DiscreteTF, DiscreteTF, DiscreteTF, None]:
    p, q = _tf("P_hat"), _tf("Q")
    return p, stable_inverse(p, q).m, q, None


@pytest.mark.parametrize("case", [_paper_case, _thrust_case])
def test_augment_T_equals_difference_of_simulations(case: Callable[[], Case]) -> None:
    """T{e_p} equals e_a from eq. (20) driven by the same d and d̂_l = L{e_p} (1e-9)."""
    p, m, q, c = case()
    n = 400
    rng = np.random.default_rng(0)
    d = np.where(np.arange(n) > 30, -0.1, 0.0) + 0.01 * rng.standard_normal(n)
    z_r = 1.0 + 0.1 * np.sin(np.arange(n) * 0.02)
    lf = _tf("L")
    sim = simulate_simulated_system(p, c, m, q, d, z_r=z_r)
    d_l = lf.simulate(sim["e_p"])
    act = simulate_actual_system(p, c, m, q, d, d_l, z_r=z_r)
    T = build_T((p, m, q, c), lf)
    assert_allclose(T.simulate(sim["e_p"]), act["e_a"], atol=1e-9)
    # and G carries d̂_l to e_a − e_p
    G = learning_path(build_F(p, m, q, c))
    assert_allclose(G.simulate(d_l), act["e_a"] - sim["e_p"], atol=1e-9)
    assert_allclose(act["d_hat_l"], d_l, atol=1e-12)


def test_augment_T_matches_printed_eq24() -> None:
    """build_T equals eq. (24) assembled literally from the block matrices."""
    p, m, q, c = _thrust_case()
    lf = _tf("L")
    P, M, Q, C, L = (as_ss(s) for s in (p, m, q, c, lf))
    nP, nM, nQ, nC, nL = (s.A.shape[0] for s in (P, M, Q, C, L))
    Z = np.zeros
    dsum = float(C.D[0, 0] + M.D[0, 0])
    A24 = np.block(
        [
            [P.A - P.B @ P.C * dsum, -P.B @ M.C, P.B @ Q.C, P.B @ C.C, -P.B @ L.C],
            [M.B @ P.C, M.A, Z((nM, nQ)), Z((nM, nC)), Z((nM, nL))],
            [-Q.B @ P.C * dsum, -Q.B @ M.C, Q.A + Q.B @ Q.C, Q.B @ C.C, -Q.B @ L.C],
            [-C.B @ P.C, Z((nC, nM)), Z((nC, nQ)), C.A, Z((nC, nL))],
            [Z((nL, nP)), Z((nL, nM)), Z((nL, nQ)), Z((nL, nC)), L.A],
        ]
    )
    B24 = np.vstack([-P.B * L.D[0, 0], Z((nM, 1)), -Q.B * L.D[0, 0], Z((nC, 1)), L.B])
    C24 = np.hstack([-P.C, Z((1, nM + nQ + nC + nL))])
    T = build_T(build_F(p, m, q, c), lf)
    assert_allclose(T.A, A24, atol=1e-12)
    assert_allclose(T.B, B24, atol=1e-12)
    assert_allclose(T.C, C24, atol=1e-12)
    assert T.D[0, 0] == 1.0


def test_augment_F_blocks_eq26() -> None:
    """F has D11 = D21 = 1, D12 = D22 = 0, B_F1 = 0, C_F2 = 0; G strictly proper; sizes add up."""
    p, m, q, c = _thrust_case()
    F = build_F(p, m, q, c)
    assert F.D11[0, 0] == 1.0
    assert F.D21[0, 0] == 1.0
    assert F.D12[0, 0] == 0.0
    assert F.D22[0, 0] == 0.0
    assert not np.any(F.B1)
    assert not np.any(F.C2)
    assert F.n_states == sum(F.sizes)
    assert learning_path(F).strictly_proper
    full = F.to_ss()
    assert full.B.shape == (F.n_states, 2)
    assert full.C.shape == (2, F.n_states)


def test_augment_nominal_no_learning_is_identity() -> None:
    """With L = 0, T = 1: the actual system reproduces the simulated one (Assumption 1)."""
    p, m, q, c = _paper_case()
    T = build_T((p, m, q, c), DiscreteTF([0.0], [1.0], DT))
    e = np.random.default_rng(1).standard_normal(100)
    assert_allclose(T.simulate(e), e, atol=1e-12)


def test_augment_rejects_biproper_plant() -> None:
    """eq. (19) needs D_P = 0."""
    with pytest.raises(ValueError, match="strictly proper"):
        build_F(DiscreteTF([1.0, 0.5], [1.0, -0.5], DT), _tf("Q"), _tf("Q"), None)
