"""Learning-filter design (paper section 3): ``d̂_l`` from the simulated tracking error ``e_p``.

One entry point, :func:`design_learning_filter`, three methods:

``paper``
    Problem (27) as stated: ``min_L ‖T‖∞`` with ``T = F ⋆ L`` (e_p → e_a), solved by the
    discrete-time LMIs of :mod:`companion.control.lmi`.  Because ``G`` (d̂_l → e_a) is strictly
    proper, ``T(∞) = D_T = 1`` for every causal L, so ``‖T‖∞ ≥ 1`` (maximum modulus) and the
    optimum is γ = 1 at L = 0.  We return that honestly: γ ≈ 1, L ≈ 0.

``weighted``
    Same synthesis with a low-pass weight W on the exogenous input (``e_p = W{w}``) and a small
    penalty ``rho`` on d̂_l: ``min ‖[T W; rho·L W]‖∞``.  Default W is the zero-order-hold first
    order low pass ``(1 − a)/(z − a)``, ``a = exp(−2π f_w Ts)``, ``f_w = 1 Hz``: the payload drop
    is a step of the thrust–weight balance (spectrum ∝ 1/f) and the altitude response of the
    identified loop P̂ (slow pole 0.976 ↔ 0.39 Hz) has its energy below ~1 Hz.  The result is
    shaped like −P̂⁻¹ (one sample late) at low frequency, as the paper's Fig. 10 L.

``lifted``
    Non-causal finite-horizon design (e_p is known offline, Algorithm 1): over ``horizon``
    samples ``e_a = e_p + G d_l`` with G the lower-triangular Toeplitz matrix of G's impulse
    response; ``d_l = argmin ‖e_a‖² + ρ‖d_l‖² + λ‖Δd_l‖²`` in closed form
    ``(GᵀG + ρI + λDᵀD) d_l = −Gᵀ e_p`` (Cholesky factor cached per design).  Since d_l = 0 is
    feasible, the lifted ``T = I + G K`` has induced 2-norm ≤ 1.

>>> from companion.control.preset import paper_preset
>>> pre = paper_preset()
>>> des = design_learning_filter("lifted", pre.F, dt_s=0.01, horizon=50)
>>> d_l = des.learning_signal(np.ones(50))
>>> d_l.shape, bool(des.gamma <= 1.0)
((50,), True)
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray

from companion.errors import DesignError

from .augment import AugmentedPlant, build_T, learning_path
from .lmi import HinfSynthesis, LftPlant, closed_loop, hinf_norm_grid, hinf_synthesize
from .lti import DiscreteLTI, DiscreteSS, as_ss

__all__ = [
    "LearningDesign",
    "Method",
    "design_learning_filter",
    "lifted_norms",
    "low_pass_weight",
    "one_plus_gl_peak",
    "toeplitz_impulse",
    "weighted_plant",
]

_log = logging.getLogger(__name__)

Array = NDArray[np.float64]
Method = Literal["paper", "weighted", "lifted"]


def low_pass_weight(bandwidth_hz: float, dt_s: float, *, order: int = 1) -> DiscreteSS:
    """ZOH first-order low pass ``((1 − a)/(z − a))^order``, unit DC gain, strictly proper.

    bandwidth_hz: float in (0, 0.5/dt_s) Hz, the corner of each first-order factor.

    >>> w = low_pass_weight(1.0, 0.01)
    >>> round(w.dcgain(), 12), w.strictly_proper
    (1.0, True)
    """
    if not 0.0 < bandwidth_hz < 0.5 / dt_s or order < 1:
        raise ValueError(f"bandwidth_hz={bandwidth_hz} Hz outside (0, Nyquist) or order < 1")
    a = math.exp(-2.0 * math.pi * bandwidth_hz * dt_s)
    A = np.diag(np.full(order, a)) + np.diag(np.full(order - 1, 1.0 - a), -1)
    B = np.zeros((order, 1))
    B[0, 0] = 1.0 - a
    C = np.zeros((1, order))
    C[0, -1] = 1.0
    return DiscreteSS(A, B, C, [[0.0]], dt_s)


def weighted_plant(F: AugmentedPlant, weight: DiscreteLTI, rho: float) -> LftPlant:
    """Generalized plant with ``e_p = W{w}`` and outputs ``z = [e_a; rho·d̂_l]``, ``y = e_p``."""
    W = as_ss(weight)
    n, nw = F.A.shape[0], W.A.shape[0]
    A = np.block([[F.A, F.B1 @ W.C], [np.zeros((nw, n)), W.A]])
    B1 = np.vstack([F.B1 @ W.D, W.B])
    B2 = np.vstack([F.B2, np.zeros((nw, F.B2.shape[1]))])
    C1 = np.block([[F.C1, F.D11 @ W.C], [np.zeros((1, n + nw))]])
    D11 = np.vstack([F.D11 @ W.D, np.zeros((1, 1))])
    D12 = np.vstack([F.D12, [[float(rho)]]])
    C2 = np.hstack([F.C2, F.D21 @ W.C])
    return LftPlant(A=A, B1=B1, B2=B2, C1=C1, C2=C2, D11=D11, D12=D12, D21=F.D21 @ W.D,
                    D22=F.D22)  # fmt: skip


@dataclass
class LearningDesign:
    """A designed learning filter; ``learning_signal(e_p) -> d̂_l`` (DOB-channel units).

    ``gamma``: the method's optimum (paper: ‖T‖∞ level; weighted: weighted level; lifted:
    induced 2-norm of the lifted T).  ``hinf_norm_T``: independent ‖T‖∞ of ``F ⋆ L`` on the
    unit circle (``None`` for lifted).  ``hinf_norm_1_plus_GL``: ``max_ω |1 + G L|`` from the
    two frequency responses directly (a second, state-space-free check).
    """

    method: Method
    dt_s: float
    gamma: float
    hinf_norm_T: float | None
    hinf_norm_1_plus_GL: float | None
    filter: DiscreteSS | None
    horizon: int | None = None
    design_time_s: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    _cho: tuple[Array, bool] | None = None
    _G: Array | None = None

    def learning_signal(self, e_p: ArrayLike) -> Array:
        """d̂_l for the whole record ``e_p`` (m, one value per sample from the drop on).

        Causal filters run from zero state.  Lifted: a record shorter than ``horizon`` is
        zero-padded (e_p assumed 0 afterwards) and the first ``len(e_p)`` samples returned.
        """
        e = np.asarray(e_p, dtype=float).ravel()
        if self.filter is not None:
            return np.asarray(self.filter.simulate(e), dtype=float).ravel()
        assert self._cho is not None
        assert self._G is not None
        assert self.horizon is not None
        if e.size > self.horizon:
            raise ValueError(f"e_p has {e.size} samples, design horizon is {self.horizon}")
        full = np.zeros(self.horizon)
        full[: e.size] = e
        d = -sla.cho_solve(self._cho, self._G.T @ full)
        return np.asarray(d[: e.size], dtype=float)

    def report(self) -> dict[str, Any]:
        """JSON-friendly summary."""
        out: dict[str, Any] = {
            "method": self.method,
            "gamma": self.gamma,
            "hinf_norm_T": self.hinf_norm_T,
            "hinf_norm_1_plus_GL": self.hinf_norm_1_plus_GL,
            "design_time_s": self.design_time_s,
            "params": dict(self.params),
            **self.extra,
            "notes": list(self.notes),
        }
        if self.filter is not None:
            tf = self.filter.to_tf()
            out["filter"] = {
                "order": int(self.filter.A.shape[0]),
                "num_z": tf.num.tolist(),
                "den_z": tf.den.tolist(),
                "dc_gain": float(tf.dcgain()),
                "hinf_norm": self.filter.hinf_norm(),
                "poles": [[float(p.real), float(p.imag)] for p in self.filter.poles()],
            }
        if self.horizon is not None:
            out["horizon"] = self.horizon
        return out


def one_plus_gl_peak(G: DiscreteLTI, L: DiscreteLTI, n_grid: int = 8000) -> float:
    """``max_ω |1 + G(e^{jω}) L(e^{jω})|`` on a log+linear grid (no state-space closed loop)."""
    g, l_tf = G.to_tf(), L.to_tf()  # vectorised polynomial evaluation
    nyq = math.pi / G.dt_s
    w = np.unique(np.concatenate([np.linspace(0.0, nyq, n_grid),
                                  np.geomspace(nyq * 1e-6, nyq, n_grid)]))  # fmt: skip
    return float(np.max(np.abs(1.0 + g.freqresp(w) * l_tf.freqresp(w))))


def _hinf_design(
    method: Method, F: AugmentedPlant, plant: LftPlant, dt_s: float, params: dict[str, Any]
) -> LearningDesign:
    t0 = time.perf_counter()
    syn: HinfSynthesis = hinf_synthesize(plant)
    L = DiscreteSS(syn.A_K, syn.B_K, syn.C_K, syn.D_K, dt_s)
    T = build_T(F, L)
    norm_T = hinf_norm_grid(T.A, T.B, T.C, T.D)
    norm_T_h1 = T.hinf_norm() if T.is_stable() else math.inf
    norm_gl = one_plus_gl_peak(learning_path(F), L)
    notes = list(syn.notes)
    if abs(norm_T - norm_gl) > 1e-3 * max(1.0, norm_T):
        notes.append(f"‖T‖∞ state space {norm_T:.6g} ≠ |1+GL| peak {norm_gl:.6g}")
    extra: dict[str, Any] = {
        "gamma_lmi": syn.gamma_lmi,
        "gamma_design": syn.gamma_design,
        "hinf_norm_closed_loop_design_plant": syn.hinf_norm_cl,
        "hinf_norm_T_lti": norm_T_h1,
        "T_stable": bool(T.is_stable()),
        "solver": syn.solver,
        "lmi_time_s": syn.solve_time_s,
    }
    if method == "paper":
        extra["note"] = (
            "G is strictly proper, so T(∞) = D_T = 1 and ‖T‖∞ ≥ 1 for every causal L: "
            "the unweighted optimum of (27) is γ = 1 at L = 0"
        )
    else:
        Acl, Bcl, Ccl, Dcl = closed_loop(plant, syn.A_K, syn.B_K, syn.C_K, syn.D_K)
        extra["hinf_norm_weighted"] = hinf_norm_grid(Acl, Bcl, Ccl, Dcl)
    return LearningDesign(
        method=method, dt_s=dt_s, gamma=syn.gamma_lmi, hinf_norm_T=norm_T,
        hinf_norm_1_plus_GL=norm_gl, filter=L, design_time_s=time.perf_counter() - t0,
        params=params, extra=extra, notes=notes,
    )  # fmt: skip


def toeplitz_impulse(G: DiscreteLTI, horizon: int) -> Array:
    """Lower-triangular Toeplitz matrix of G's impulse response (``e = G_mat @ u``)."""
    imp = np.zeros(horizon)
    imp[0] = 1.0
    g = np.asarray(as_ss(G).simulate(imp), dtype=float).ravel()
    return np.asarray(sla.toeplitz(g, np.zeros(horizon)), dtype=float)


def _lifted_design(
    F: AugmentedPlant, dt_s: float, horizon: int, rho: float, smooth: float, norms: bool
) -> LearningDesign:
    if horizon < 2 or rho < 0.0 or smooth < 0.0 or rho + smooth <= 0.0:
        raise DesignError("lifted design needs horizon ≥ 2, rho ≥ 0, smooth ≥ 0, rho+smooth > 0")
    t0 = time.perf_counter()
    Gm = toeplitz_impulse(learning_path(F), horizon)
    H = np.asarray(sla.blas.dsyrk(1.0, Gm, trans=1, lower=1), dtype=float)  # GᵀG, lower half
    H[np.diag_indices(horizon)] += rho
    if smooth > 0.0:
        Dm = np.eye(horizon) - np.eye(horizon, k=-1)  # Δd(k) = d(k) − d(k−1), d(−1) = 0
        H += smooth * (Dm.T @ Dm)
    cho = sla.cho_factor(H, lower=True, overwrite_a=True, check_finite=False)
    dt = time.perf_counter() - t0
    des = LearningDesign(
        method="lifted", dt_s=dt_s, gamma=math.nan, hinf_norm_T=None, hinf_norm_1_plus_GL=None,
        filter=None, horizon=horizon, design_time_s=dt,
        params={"rho": rho, "smooth": smooth, "horizon": horizon}, _cho=cho, _G=Gm,
    )  # fmt: skip
    # Lifted T = I + G K, K = −H⁻¹Gᵀ, so T = I − G H⁻¹ Gᵀ is symmetric with spectrum in [0, 1].
    # G's first row is zero (strictly proper), so T e₀ = e₀ and ‖T‖₂ = 1 exactly: the first
    # sample of e_a cannot be changed.  The informative number is ‖T‖ on records with
    # e_p(0) = 0, i.e. the trailing block T[1:, 1:].
    des.extra = {"factorisation_time_s": dt}
    if norms:
        t1 = time.perf_counter()
        des.gamma, tail = lifted_norms(Gm, cho)
        des.extra.update({"lifted_T_norm": des.gamma, "lifted_T_norm_after_first_sample": tail,
                          "norms_time_s": time.perf_counter() - t1})  # fmt: skip
    return des


def lifted_norms(Gm: Array, cho: tuple[Array, bool]) -> tuple[float, float]:
    """(‖T‖₂, ‖T[1:, 1:]‖₂) of the lifted ``T = I − G H⁻¹ Gᵀ`` by a dense symmetric eigensolver."""
    T = np.eye(Gm.shape[0]) - Gm @ sla.cho_solve(cho, Gm.T)
    T = (T + T.T) / 2
    full = float(np.max(np.abs(sla.eigvalsh(T))))
    tail = float(np.max(np.abs(sla.eigvalsh(T[1:, 1:]))))
    return full, tail


def design_learning_filter(
    method: Method,
    F: AugmentedPlant,
    *,
    dt_s: float,
    horizon: int = 770,
    rho: float | None = None,
    weight: DiscreteLTI | None = None,
    weight_hz: float = 1.0,
    smooth: float = 0.0,
    norms: bool = True,
) -> LearningDesign:
    """Design d̂_l = L{e_p} for the augmented plant ``F`` (eqs. 25–26) with sample time dt_s (s).

    horizon: samples of the lifted record (770 = 7.7 s at 0.01 s).  rho: d̂_l penalty
    (weighted: default 0.05, dimensionless gain; lifted: default 1e-3 on ‖d_l‖²).  weight:
    W for ``weighted`` (default :func:`low_pass_weight` at ``weight_hz`` Hz).  smooth: λ on
    ‖Δd_l‖² for ``lifted``.  norms: lifted only; False skips the dense
    ‖T‖ evaluation (``gamma`` stays NaN), e.g. for timing the design itself.
    """
    if abs(F.dt_s - dt_s) > 1e-12 * dt_s:
        raise DesignError(f"F has dt_s={F.dt_s} s, asked for {dt_s} s")
    if method == "paper":
        return _hinf_design("paper", F, LftPlant.of(F), dt_s, {})
    if method == "weighted":
        r = 0.05 if rho is None else float(rho)
        W = low_pass_weight(weight_hz, dt_s) if weight is None else weight
        params = {"rho": r, "weight": "custom" if weight is not None else
                  f"first-order ZOH low pass at {weight_hz:g} Hz"}  # fmt: skip
        return _hinf_design("weighted", F, weighted_plant(F, W, r), dt_s, params)
    if method == "lifted":
        r = 1e-3 if rho is None else float(rho)
        return _lifted_design(F, dt_s, int(horizon), r, smooth, norms)
    raise DesignError(f"unknown learning-filter method {method!r}")
