"""Simulated/actual systems (eqs. 19–20) and the augmented plant F, T and G (eqs. 21–26).

Time domain, per sample k (P̂ and Q strictly proper, M and C may have feedthrough):
``z = C_P x_P``, ``e = z_r − z``, ``u1 = C{e}``, ``m = M{z}``, ``q = C_Q x_Q``,
``d̂ = m − q (+ d̂_l)``, ``u2 = u1 − d̂``, ``x_P ← A_P x_P + B_P (u2 + d)``, ``x_Q ← … B_Q u2``.

With the differences x̃ = x_actual − x_simulated, ``e_a − e_p = −C_P x̃_P`` (21) and
``u_a2 − u_p2 = −(D_C + D_M) C_P x̃_P − C_M x̃_M + C_Q x̃_Q + C_C x̃_C − d̂_l`` (22), so

    A_F = [[A_P − B_P(D_C+D_M)C_P, −B_P C_M, B_P C_Q,       B_P C_C],
           [B_M C_P,               A_M,      0,             0      ],
           [−B_Q(D_C+D_M)C_P,      −B_Q C_M, A_Q + B_Q C_Q, B_Q C_C],
           [−B_C C_P,              0,        0,             A_C    ]]
    B_F1 = 0, B_F2 = [−B_P; 0; −B_Q; 0], C_F1 = [−C_P 0 0 0], C_F2 = 0,
    D_F11 = 1, D_F12 = 0, D_F21 = 1, D_F22 = 0.

Check against the paper: this derivation agrees with the printed A-matrix of eqs. (24)/(25)
term by term (for SISO blocks ``B_P C_P (D_C + D_M)`` is the same product). Two printing
slips: in eq. (25) the second output row's matrix is labelled ``C_L`` but is ``C_F2 = 0`` of
eq. (26); and T is the lower LFT of F with L (eq. 24), D_T = D_F11 = 1, so T is not strictly
proper while G = (d̂_l → e_a) = C_F1 (zI − A_F)⁻¹ B_F2 is (D_F12 = 0). The tests rebuild eq. (24)
literally and compare it with :func:`build_T`, and check T against time-domain simulation.

>>> from companion.control.lti import DiscreteTF
>>> p = DiscreteTF.from_z_inverse([0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215], 0.01)
>>> q = DiscreteTF.from_z_inverse([0.0, 0.4425], [1.0, -0.3679], 0.01)
>>> from companion.control.dob import stable_inverse
>>> F = build_F(p, stable_inverse(p, q).m, q, None)
>>> F.A.shape, learning_path(F).strictly_proper
((5, 5), True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .lti import DiscreteLTI, DiscreteSS, as_ss

__all__ = [
    "AugmentedPlant",
    "build_F",
    "build_T",
    "learning_path",
    "simulate_actual_system",
    "simulate_simulated_system",
]

FloatArray = npt.NDArray[np.float64]


def _zero_c(dt_s: float) -> DiscreteSS:
    return DiscreteSS(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[0.0]], dt_s)


def _blocks(
    p: DiscreteLTI, c: DiscreteLTI | None, m: DiscreteLTI, q: DiscreteLTI
) -> tuple[DiscreteSS, DiscreteSS, DiscreteSS, DiscreteSS]:
    sp, sm, sq = as_ss(p), as_ss(m), as_ss(q)
    sc = _zero_c(sp.dt_s) if c is None else as_ss(c)
    for name, s in (("P", sp), ("C", sc), ("M", sm), ("Q", sq)):
        if not s.is_siso:
            raise ValueError(f"{name} must be SISO")
        if abs(s.dt_s - sp.dt_s) > 1e-12 * sp.dt_s:
            raise ValueError(f"{name} has dt_s={s.dt_s} s, P has {sp.dt_s} s")
    if np.any(sp.D):
        raise ValueError("P must be strictly proper (D_P = 0, eq. 19)")
    if np.any(sq.D):
        raise ValueError("Q must be strictly proper (D_Q = 0, eq. 19)")
    return sp, sc, sm, sq


def _simulate(
    p: DiscreteLTI,
    c: DiscreteLTI | None,
    m: DiscreteLTI,
    q: DiscreteLTI,
    d: npt.ArrayLike,
    d_l: npt.ArrayLike | None,
    z_r: npt.ArrayLike | None,
) -> dict[str, FloatArray]:
    sp, sc, sm, sq = _blocks(p, c, m, q)
    dd = np.asarray(d, dtype=float).ravel()
    n = dd.size
    dl = np.zeros(n) if d_l is None else np.broadcast_to(np.asarray(d_l, dtype=float), (n,))
    zr = np.zeros(n) if z_r is None else np.broadcast_to(np.asarray(z_r, dtype=float), (n,))
    xp, xc, xm, xq = (np.zeros(s.A.shape[0]) for s in (sp, sc, sm, sq))
    out = {k: np.zeros(n) for k in ("z", "e", "u1", "u2", "m", "q", "d_hat_o", "d_hat")}
    for k in range(n):
        z = float(sp.C[0] @ xp)
        e = zr[k] - z
        u1 = float(sc.C[0] @ xc + sc.D[0, 0] * e)
        mk = float(sm.C[0] @ xm + sm.D[0, 0] * z)
        qk = float(sq.C[0] @ xq)
        d_hat = mk - qk + dl[k]
        u2 = u1 - d_hat
        xp = sp.A @ xp + sp.B[:, 0] * (u2 + dd[k])
        xc = sc.A @ xc + sc.B[:, 0] * e
        xm = sm.A @ xm + sm.B[:, 0] * z
        xq = sq.A @ xq + sq.B[:, 0] * u2
        for key, val in (
            ("z", z),
            ("e", e),
            ("u1", u1),
            ("u2", u2),
            ("m", mk),
            ("q", qk),
            ("d_hat_o", mk - qk),
            ("d_hat", d_hat),
        ):
            out[key][k] = val
    return out


def simulate_simulated_system(
    p_hat: DiscreteLTI,
    c: DiscreteLTI | None,
    m: DiscreteLTI,
    q: DiscreteLTI,
    d_p: npt.ArrayLike,
    z_r: npt.ArrayLike | None = None,
) -> dict[str, FloatArray]:
    """Eq. (19) from zero state: disturbance ``d_p`` (DOB-channel units), reference ``z_r`` (m,
    scalar or per sample, default 0). ``c=None`` is the zero controller (position mode).

    Returns arrays ``z_p, e_p, u_p1, u_p2, m_p, q_p, d_hat_p`` (``d̂_p = m_p − q_p``).
    """
    r = _simulate(p_hat, c, m, q, d_p, None, z_r)
    return {
        "z_p": r["z"],
        "e_p": r["e"],
        "u_p1": r["u1"],
        "u_p2": r["u2"],
        "m_p": r["m"],
        "q_p": r["q"],
        "d_hat_p": r["d_hat_o"],
    }


def simulate_actual_system(
    p: DiscreteLTI,
    c: DiscreteLTI | None,
    m: DiscreteLTI,
    q: DiscreteLTI,
    d_a: npt.ArrayLike,
    d_l: npt.ArrayLike,
    z_r: npt.ArrayLike | None = None,
) -> dict[str, FloatArray]:
    """Eq. (20) from zero state with learning signal ``d_l`` (per sample, e.g. ``L{e_p}``).

    Returns ``z_a, e_a, u_a1, u_a2, m_a, q_a, d_hat_o, d_hat_l, d_hat_a``.
    """
    r = _simulate(p, c, m, q, d_a, d_l, z_r)
    return {
        "z_a": r["z"],
        "e_a": r["e"],
        "u_a1": r["u1"],
        "u_a2": r["u2"],
        "m_a": r["m"],
        "q_a": r["q"],
        "d_hat_o": r["d_hat_o"],
        "d_hat_l": r["d_hat"] - r["d_hat_o"],
        "d_hat_a": r["d_hat"],
    }


@dataclass(frozen=True)
class AugmentedPlant:
    """F of eqs. (25)–(26): inputs (e_p, d̂_l), outputs (e_a, e_p); state [x̃_P, x̃_M, x̃_Q, x̃_C].

    ``sizes`` gives the state count of each block in that order; ``dt_s`` the sample time (s).
    """

    A: FloatArray
    B1: FloatArray
    B2: FloatArray
    C1: FloatArray
    C2: FloatArray
    D11: FloatArray
    D12: FloatArray
    D21: FloatArray
    D22: FloatArray
    dt_s: float
    sizes: tuple[int, int, int, int]

    @property
    def n_states(self) -> int:
        """Order of F."""
        return int(self.A.shape[0])

    def to_ss(self) -> DiscreteSS:
        """The 2-input, 2-output system ``[e_a; e_p] = F [e_p; d̂_l]``."""
        B = np.hstack([self.B1, self.B2])
        C = np.vstack([self.C1, self.C2])
        D = np.block([[self.D11, self.D12], [self.D21, self.D22]])
        return DiscreteSS(self.A, B, C, D, self.dt_s)


def build_F(
    p_hat: DiscreteLTI, m: DiscreteLTI, q: DiscreteLTI, c: DiscreteLTI | None
) -> AugmentedPlant:
    """Eqs. (25)–(26) from SISO blocks P̂, M, Q and C (``None``: zero controller)."""
    sp, sc, sm, sq = _blocks(p_hat, c, m, q)
    nP, nM, nQ, nC = (s.A.shape[0] for s in (sp, sm, sq, sc))
    dsum = float(sc.D[0, 0] + sm.D[0, 0])
    Z = np.zeros
    A = np.block(
        [
            [sp.A - dsum * sp.B @ sp.C, -sp.B @ sm.C, sp.B @ sq.C, sp.B @ sc.C],
            [sm.B @ sp.C, sm.A, Z((nM, nQ)), Z((nM, nC))],
            [-dsum * sq.B @ sp.C, -sq.B @ sm.C, sq.A + sq.B @ sq.C, sq.B @ sc.C],
            [-sc.B @ sp.C, Z((nC, nM)), Z((nC, nQ)), sc.A],
        ]
    )
    n = A.shape[0]
    B2 = np.vstack([-sp.B, Z((nM, 1)), -sq.B, Z((nC, 1))])
    C1 = np.hstack([-sp.C, Z((1, nM + nQ + nC))])
    one, zero = np.ones((1, 1)), np.zeros((1, 1))
    return AugmentedPlant(
        A=A,
        B1=Z((n, 1)),
        B2=B2,
        C1=C1,
        C2=Z((1, n)),
        D11=one,
        D12=zero,
        D21=one.copy(),
        D22=zero.copy(),
        dt_s=sp.dt_s,
        sizes=(nP, nM, nQ, nC),
    )


def build_T(
    F_or_parts: AugmentedPlant | tuple[DiscreteLTI, DiscreteLTI, DiscreteLTI, DiscreteLTI | None],
    L: DiscreteLTI,
) -> DiscreteSS:
    """T = e_p → e_a (eq. 24): lower LFT of F with ``d̂_l = L{e_p}``; state [x_F, x_L].

    ``F_or_parts``: an :class:`AugmentedPlant` or ``(p_hat, m, q, c)`` for :func:`build_F`.
    """
    F = F_or_parts if isinstance(F_or_parts, AugmentedPlant) else build_F(*F_or_parts)
    sl = as_ss(L)
    nF, nL = F.n_states, sl.A.shape[0]
    W = np.linalg.inv(np.eye(sl.D.shape[0]) - sl.D @ F.D22)
    Ux, UL, Uw = W @ sl.D @ F.C2, W @ sl.C, W @ sl.D @ F.D21
    A = np.block(
        [
            [F.A + F.B2 @ Ux, F.B2 @ UL],
            [sl.B @ (F.C2 + F.D22 @ Ux), sl.A + sl.B @ F.D22 @ UL],
        ]
    )
    B = np.vstack([F.B1 + F.B2 @ Uw, sl.B @ (F.D21 + F.D22 @ Uw)])
    C = np.hstack([F.C1 + F.D12 @ Ux, F.D12 @ UL])
    D = F.D11 + F.D12 @ Uw
    assert A.shape == (nF + nL, nF + nL)
    return DiscreteSS(A, B, C, D, F.dt_s)


def learning_path(F: AugmentedPlant) -> DiscreteSS:
    """G: d̂_l → e_a, ``(A_F, B_F2, C_F1, D_F12)``; strictly proper."""
    return DiscreteSS(F.A, F.B2, F.C1, F.D12, F.dt_s)
