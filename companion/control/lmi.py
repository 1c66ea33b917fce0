"""Discrete-time H∞ output-feedback synthesis by LMIs (Gahinet & Apkarian 1994).

The paper's eqs. (28)–(33) print the continuous-time bounded-real-lemma (BRL) conditions; the
learning filter runs at ``Ts = 0.01 s``, so this module implements the *discrete-time* version
of the same projection result.  For the generalized plant

    x(k+1) = A x + B1 w + B2 u
    z(k)   = C1 x + D11 w + D12 u
    y(k)   = C2 x + D21 w + D22 u          (D22 = 0 required)

a full-order controller with ``‖T_zw‖∞ < γ`` exists iff there are symmetric ``R, S`` with

    N_Rᵀ [A R Aᵀ − R,   A R C1ᵀ,       B1 ] N_R ≺ 0,   N_R = [null([B2ᵀ D12ᵀ])  0]
         [C1 R Aᵀ,     −γI + C1 R C1ᵀ, D11]                 [0                  I]
         [B1ᵀ,          D11ᵀ,         −γI ]

    N_Sᵀ [Aᵀ S A − S,   Aᵀ S B1,       C1ᵀ ] N_S ≺ 0,   N_S = [null([C2 D21])  0]
         [B1ᵀ S A,     −γI + B1ᵀ S B1, D11ᵀ]                 [0              I]
         [C1,           D11,          −γI  ]

    [R I; I S] ⪰ 0.

The controller is rebuilt as in the paper: ``U Vᵀ = I − R S`` (SVD), ``X_cl`` from eq. (33),
then the closed-loop BRL with ``X_cl`` fixed is an LMI in the controller matrices.  The
achieved ``‖T‖∞`` is always re-computed independently on a dense unit-circle grid
(:func:`hinf_norm_grid`), never taken from the solver.

Example (a stable first-order plant with direct feedthrough w → z: γ* = 1 at K = 0):

>>> import numpy as np
>>> P = LftPlant(A=np.array([[0.5]]), B1=np.zeros((1, 1)), B2=np.array([[1.0]]),
...              C1=np.array([[1.0]]), C2=np.zeros((1, 1)), D11=np.ones((1, 1)),
...              D12=np.zeros((1, 1)), D21=np.ones((1, 1)), D22=np.zeros((1, 1)))
>>> res = hinf_synthesize(P)
>>> bool(abs(res.gamma_lmi - 1.0) < 1e-3), bool(res.hinf_norm_cl < 1.01)
(True, True)
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import cvxpy as _cvxpy
import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from companion.errors import DesignError

__all__ = [
    "HinfSynthesis",
    "LftPlant",
    "PlantLike",
    "closed_loop",
    "hinf_norm_grid",
    "hinf_synthesize",
]

_log = logging.getLogger(__name__)

# cvxpy ships partial annotations (no ``bmat``, untyped ``solve``); treat it as dynamic.
cp: Any = _cvxpy

Array = NDArray[np.float64]


class PlantLike(Protocol):
    """Anything carrying the nine generalized-plant matrices (e.g. ``augment.AugmentedPlant``)."""

    @property
    def A(self) -> Array: ...
    @property
    def B1(self) -> Array: ...
    @property
    def B2(self) -> Array: ...
    @property
    def C1(self) -> Array: ...
    @property
    def C2(self) -> Array: ...
    @property
    def D11(self) -> Array: ...
    @property
    def D12(self) -> Array: ...
    @property
    def D21(self) -> Array: ...
    @property
    def D22(self) -> Array: ...


@dataclass(frozen=True)
class LftPlant:
    """Plain generalized plant (numpy matrices, discrete time); see module docstring."""

    A: Array
    B1: Array
    B2: Array
    C1: Array
    C2: Array
    D11: Array
    D12: Array
    D21: Array
    D22: Array

    @classmethod
    def of(cls, plant: PlantLike) -> LftPlant:
        """Copy any :class:`PlantLike` into 2-D float arrays, checking every shape."""
        m = {k: np.atleast_2d(np.asarray(getattr(plant, k), dtype=float)) for k in _NAMES}
        n = m["A"].shape[0]
        m1, m2 = m["B1"].shape[1], m["B2"].shape[1]
        p1, p2 = m["C1"].shape[0], m["C2"].shape[0]
        want = {
            "A": (n, n), "B1": (n, m1), "B2": (n, m2), "C1": (p1, n), "C2": (p2, n),
            "D11": (p1, m1), "D12": (p1, m2), "D21": (p2, m1), "D22": (p2, m2),
        }  # fmt: skip
        for k, shape in want.items():
            if m[k].shape != shape:
                raise DesignError(f"plant matrix {k} has shape {m[k].shape}, expected {shape}")
        return cls(**m)


_NAMES = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")


@dataclass(frozen=True)
class HinfSynthesis:
    """Result of :func:`hinf_synthesize`.

    ``gamma_lmi``: optimum of the R/S problem (a lower bound up to solver tolerance);
    ``gamma_design``: the backed-off level at which R, S were re-solved for conditioning;
    ``hinf_norm_cl``: independent grid value of the closed-loop ‖T_zw‖∞.
    """

    A_K: Array
    B_K: Array
    C_K: Array
    D_K: Array
    gamma_lmi: float
    gamma_design: float
    hinf_norm_cl: float
    closed_loop_stable: bool
    R: Array
    S: Array
    solver: str
    solve_time_s: float
    notes: list[str] = field(default_factory=list)


def _null(M: Array) -> Array:
    """Orthonormal basis of the right null space of ``M`` (columns)."""
    return np.asarray(sla.null_space(M), dtype=float)


def _sym(X: cp.Expression) -> cp.Expression:
    return (X + X.T) / 2


def _solve(problem: cp.Problem, solvers: tuple[str, ...]) -> str:
    """Solve with the first solver that returns an optimal status; return its name."""
    last = "not run"
    for name in solvers:
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": every result is re-checked independently.
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=name)
        except cp.error.SolverError as exc:
            last = f"{name}: {exc}"
            continue
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return name
        last = f"{name}: {problem.status}"
    raise DesignError(f"LMI problem not solved ({last})")


def _rs_problem(
    P: LftPlant, eps: float, gamma_fixed: float | None, bound: float = 1e3
) -> tuple[cp.Problem, cp.Variable, cp.Variable, cp.Variable | float]:
    n = P.A.shape[0]
    m1, p1 = P.B1.shape[1], P.C1.shape[0]
    NR = _null(np.hstack([P.B2.T, P.D12.T]))
    NS = _null(np.hstack([P.C2, P.D21]))
    R = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    g: cp.Variable | float = cp.Variable(nonneg=True) if gamma_fixed is None else gamma_fixed
    A, B1, C1, D11 = P.A, P.B1, P.C1, P.D11
    mid_r = cp.bmat([
        [A @ R @ A.T - R, A @ R @ C1.T],
        [C1 @ R @ A.T, -g * np.eye(p1) + C1 @ R @ C1.T],
    ])  # fmt: skip
    right_r = np.vstack([B1, D11])
    WR = sla.block_diag(NR, np.eye(m1))
    big_r = cp.bmat([[mid_r, right_r], [right_r.T, -g * np.eye(m1)]])
    mid_s = cp.bmat([
        [A.T @ S @ A - S, A.T @ S @ B1],
        [B1.T @ S @ A, -g * np.eye(m1) + B1.T @ S @ B1],
    ])  # fmt: skip
    right_s = np.vstack([C1.T, D11.T])
    WS = sla.block_diag(NS, np.eye(p1))
    big_s = cp.bmat([[mid_s, right_s], [right_s.T, -g * np.eye(p1)]])
    lmi_r = _sym(WR.T @ big_r @ WR)
    lmi_s = _sym(WS.T @ big_s @ WS)
    coupling = _sym(cp.bmat([[R, np.eye(n)], [np.eye(n), S]]))
    if gamma_fixed is None:
        assert isinstance(g, cp.Variable)
        cons = [
            lmi_r << -eps * np.eye(lmi_r.shape[0]),
            lmi_s << -eps * np.eye(lmi_s.shape[0]),
            coupling >> 0,
        ]
        return cp.Problem(cp.Minimize(g), cons), R, S, g
    # Conditioning pass at a backed-off γ: maximise a common margin δ on all three LMIs with
    # R, S ⪯ bound·I, so X_cl of eq. (33) is well scaled and the controller BRL strictly feasible.
    d = cp.Variable()
    cons = [
        lmi_r << -d * np.eye(lmi_r.shape[0]),
        lmi_s << -d * np.eye(lmi_s.shape[0]),
        coupling >> d * np.eye(2 * n),
        R << bound * np.eye(n),
        S << bound * np.eye(n),
        d <= 1.0,
    ]
    return cp.Problem(cp.Maximize(d), cons), R, S, g


def _balance(P: LftPlant, reg: float = 1e-10) -> LftPlant:
    """State-coordinate change to a (regularised) balanced realisation; I/O maps unchanged.

    The augmented plants of this project carry near pole–zero cancellations (P̂'s slow pole
    against M's zero), which makes the raw realisation badly scaled for the SDP solvers.
    """
    A = P.A
    n = A.shape[0]
    if n == 0 or np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return P
    B = np.hstack([P.B1, P.B2])
    C = np.vstack([P.C1, P.C2])
    Wc = sla.solve_discrete_lyapunov(A, B @ B.T)
    Wo = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    s = max(float(np.trace(Wc)), float(np.trace(Wo)), 1e-300)
    Lc = np.linalg.cholesky((Wc + Wc.T) / 2 + reg * s * np.eye(n))
    Lo = np.linalg.cholesky((Wo + Wo.T) / 2 + reg * s * np.eye(n))
    U, sv, Vt = np.linalg.svd(Lo.T @ Lc)
    T = Lc @ Vt.T @ np.diag(sv**-0.5)
    Ti = np.diag(sv**-0.5) @ U.T @ Lo.T
    return LftPlant(A=Ti @ A @ T, B1=Ti @ P.B1, B2=Ti @ P.B2, C1=P.C1 @ T, C2=P.C2 @ T,
                    D11=P.D11, D12=P.D12, D21=P.D21, D22=P.D22)  # fmt: skip


def _xcl_from_rs(R: Array, S: Array) -> Array:
    """Closed-loop Lyapunov matrix from eqs. (32)–(33) (full-order controller)."""
    n = R.shape[0]
    Us, sv, Vt = np.linalg.svd(np.eye(n) - R @ S)
    U = Us * np.sqrt(sv)
    V = Vt.T * np.sqrt(sv)
    left = np.block([[S, np.eye(n)], [V.T, np.zeros((n, n))]])
    right = np.block([[np.eye(n), R], [np.zeros((n, n)), U.T]])
    X = np.linalg.solve(right.T, left.T).T  # X right = left
    return (X + X.T) / 2


def closed_loop(
    P: LftPlant, A_K: Array, B_K: Array, C_K: Array, D_K: Array
) -> tuple[Array, Array, Array, Array]:
    """Lower LFT of ``P`` with controller ``u = K y`` (D22 = 0): returns (A, B, C, D)."""
    A = np.block([[P.A + P.B2 @ D_K @ P.C2, P.B2 @ C_K], [B_K @ P.C2, A_K]])
    B = np.vstack([P.B1 + P.B2 @ D_K @ P.D21, B_K @ P.D21])
    C = np.hstack([P.C1 + P.D12 @ D_K @ P.C2, P.D12 @ C_K])
    D = P.D11 + P.D12 @ D_K @ P.D21
    return A, B, C, D


def hinf_norm_grid(
    A: Array, B: Array, C: Array, D: Array, *, n_grid: int = 4000, refine: int = 5
) -> float:
    """Peak of σ̄(D + C (e^{jω} I − A)⁻¹ B) over ω ∈ [0, π] rad/sample.

    Evaluated on the unit circle whether or not ``A`` is stable (for an unstable ``A`` this is
    the L∞ norm, not a bounded-operator norm).  Dense log+linear grid, then local golden-section
    refinement around the ``refine`` largest samples.  Independent of the LMI machinery.

    >>> hinf_norm_grid(np.array([[0.5]]), np.array([[1.0]]), np.array([[0.5]]), np.zeros((1, 1)))
    1.0
    """
    A, B, C, D = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (A, B, C, D))
    n = A.shape[0]

    def sigma(w: Array) -> Array:
        if n == 0:
            return np.full(w.shape, float(np.linalg.norm(D, 2)))
        zI = np.exp(1j * w)[:, None, None] * np.eye(n)[None]
        H = C[None] @ np.linalg.solve(zI - A[None], np.broadcast_to(B, (w.size, *B.shape)))
        H = H + D[None]
        return np.asarray(np.linalg.norm(H, ord=2, axis=(1, 2)), dtype=float)

    w = np.unique(np.concatenate([[0.0, np.pi], np.geomspace(1e-6, np.pi, n_grid),
                                  np.linspace(0.0, np.pi, n_grid)]))  # fmt: skip
    s = sigma(w)
    best = float(np.max(s))
    for i in np.argsort(s)[-refine:]:
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
        g = (np.sqrt(5.0) - 1) / 2
        a, b = lo, hi
        for _ in range(60):
            c1, c2 = b - g * (b - a), a + g * (b - a)
            if sigma(np.array([c1]))[0] > sigma(np.array([c2]))[0]:
                b = c2
            else:
                a = c1
        best = max(best, float(sigma(np.array([(a + b) / 2]))[0]))
    return best


def hinf_synthesize(
    plant: PlantLike,
    *,
    eps: float = 1e-9,
    backoffs: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 0.6, 1.0),
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> HinfSynthesis:
    """Full-order discrete-time H∞ controller minimising ‖T_zw‖∞ (see module docstring).

    eps: float in (0, 1e-3], strictness margin of the LMIs.  backoffs: relative increases of
    γ over the LMI optimum tried in turn for the conditioning pass and the controller LMI; the
    first one whose rebuilt controller is stable with grid ‖T‖∞ ≤ γ_design·(1 + 1e-2) is kept
    (otherwise the best one, with a note).  Raises :class:`DesignError` if ``D22 ≠ 0`` or no
    solver succeeds.
    """
    t0 = time.perf_counter()
    P = _balance(LftPlant.of(plant))
    notes: list[str] = []
    if np.any(np.abs(P.D22) > 0):
        raise DesignError("hinf_synthesize needs D22 = 0 (loop-shift the plant first)")
    n = P.A.shape[0]
    prob, _R, _S, g = _rs_problem(P, eps, None)
    solver = _solve(prob, solvers)
    assert isinstance(g, cp.Variable)
    gamma_lmi = float(g.value)
    best: HinfSynthesis | None = None
    for bo in backoffs:
        gamma_design = gamma_lmi * (1.0 + bo) + eps
        try:
            Rv, Sv = _conditioned_rs(P, eps, gamma_design, solvers)
            X = _xcl_from_rs(Rv, Sv)
            A_K, B_K, C_K, D_K = _controller_from_x(P, X, gamma_design, solvers)
        except (DesignError, np.linalg.LinAlgError) as exc:
            notes.append(f"backoff {bo:g}: {exc}")
            continue
        Acl, Bcl, Ccl, Dcl = closed_loop(P, A_K, B_K, C_K, D_K)
        stable = bool(np.max(np.abs(np.linalg.eigvals(Acl)), initial=0.0) < 1.0)
        norm = hinf_norm_grid(Acl, Bcl, Ccl, Dcl)
        cand = HinfSynthesis(
            A_K=A_K, B_K=B_K, C_K=C_K, D_K=D_K, gamma_lmi=gamma_lmi, gamma_design=gamma_design,
            hinf_norm_cl=norm, closed_loop_stable=stable, R=Rv, S=Sv, solver=solver,
            solve_time_s=0.0, notes=list(notes),
        )  # fmt: skip
        if stable and (best is None or not best.closed_loop_stable or norm < best.hinf_norm_cl):
            best = cand
        if stable and norm <= gamma_design * (1 + 1e-2):
            break
        notes.append(f"backoff {bo:g}: stable={stable} grid ‖T‖∞={norm:.6g} > γ={gamma_design:.6g}")
    if best is None:
        raise DesignError(f"no stabilising controller rebuilt from R, S: {notes}")
    dt = time.perf_counter() - t0
    if best.hinf_norm_cl > best.gamma_design * (1 + 1e-2):
        notes.append("kept the best controller found; its ‖T‖∞ exceeds γ_design by > 1 %")
    _log.info("H∞ synthesis: n=%d γ_lmi=%.6g γ_design=%.6g ‖T‖∞=%.6g (%.2f s, %s)",
              n, gamma_lmi, best.gamma_design, best.hinf_norm_cl, dt, solver)  # fmt: skip
    return replace(best, solve_time_s=dt, notes=notes)


def _conditioned_rs(
    P: LftPlant, eps: float, gamma: float, solvers: tuple[str, ...]
) -> tuple[Array, Array]:
    """R, S at level ``gamma`` with [R I; I S] kept off the cone boundary where possible."""
    for bound in (1e2, 1e3, 1e4):
        prob, R, S, _ = _rs_problem(P, eps, gamma, bound)
        try:
            _solve(prob, solvers)
        except DesignError:
            continue
        Rv, Sv = np.asarray(R.value), np.asarray(S.value)
        return (Rv + Rv.T) / 2, (Sv + Sv.T) / 2
    raise DesignError(f"R, S problem infeasible at γ = {gamma:.6g}")


def _controller_from_x(
    P: LftPlant, X: Array, gamma: float, solvers: tuple[str, ...]
) -> tuple[Array, Array, Array, Array]:
    """Solve the closed-loop discrete BRL with ``X_cl`` fixed for Ω = [A_K B_K; C_K D_K].

    Uses the congruence-transformed form (no ``X⁻¹``)::

        [−X, X A_cl, X B_cl, 0; ·, −X, 0, C_clᵀ; ·, ·, −γI, D_clᵀ; ·, ·, ·, −γI] ≺ −s I

    and maximises the margin ``s`` (≤ 1) at the fixed level ``gamma``.
    """
    n = P.A.shape[0]
    nk = X.shape[0] - n
    m1, m2 = P.B1.shape[1], P.B2.shape[1]
    p1, p2 = P.C1.shape[0], P.C2.shape[0]
    Om = cp.Variable((nk + m2, nk + p2))
    # Affine closed loop: A_cl = A0 + B0 Ω C0, B_cl = B10 + B0 Ω D21t, C_cl = C10 + D12t Ω C0, ...
    A0 = sla.block_diag(P.A, np.zeros((nk, nk)))
    B0 = np.block([[np.zeros((n, nk)), P.B2], [np.eye(nk), np.zeros((nk, m2))]])
    C0 = np.block([[np.zeros((nk, n)), np.eye(nk)], [P.C2, np.zeros((p2, nk))]])
    B10 = np.vstack([P.B1, np.zeros((nk, m1))])
    C10 = np.hstack([P.C1, np.zeros((p1, nk))])
    D12t = np.hstack([np.zeros((p1, nk)), P.D12])
    D21t = np.vstack([np.zeros((nk, m1)), P.D21])
    Acl = A0 + B0 @ Om @ C0
    Bcl = B10 + B0 @ Om @ D21t
    Ccl = C10 + D12t @ Om @ C0
    Dcl = P.D11 + D12t @ Om @ D21t
    N = n + nk
    M = cp.bmat([
        [-X, X @ Acl, X @ Bcl, np.zeros((N, p1))],
        [Acl.T @ X, -X, np.zeros((N, m1)), Ccl.T],
        [Bcl.T @ X, np.zeros((m1, N)), -gamma * np.eye(m1), Dcl.T],
        [np.zeros((p1, N)), Ccl, Dcl, -gamma * np.eye(p1)],
    ])  # fmt: skip
    s = cp.Variable()
    cons = [_sym(M) << -s * np.eye(2 * N + m1 + p1), s <= 1.0]
    prob = cp.Problem(cp.Maximize(s), cons)
    _solve(prob, solvers)
    if s.value is None or float(s.value) <= 0.0:
        raise DesignError(f"closed-loop BRL with X_cl not strictly feasible (margin {s.value})")
    Omv = np.asarray(Om.value)
    return Omv[:nk, :nk], Omv[:nk, nk:], Omv[nk:, :nk], Omv[nk:, nk:]
