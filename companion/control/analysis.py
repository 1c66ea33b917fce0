"""Section-2.3 design checks: minimum phase, eq. (7)/(9) closed-loop roots, small gain (eq. 17).

- P̂ minimum phase: zeros strictly inside the unit circle (else report the approximation used
  by :func:`~companion.control.dob.stable_inverse`).
- Closed loop with the DOB: the roots of ``d_P d_C d_M d_Q · (1 − Q + P(C + M))`` (the
  characteristic equation of eq. (7); with M = Q·P̂⁻¹ and P = P̂(1 + Δ) it is eq. (9)). No
  cancellation is done, so hidden modes (e.g. M's poles at P̂'s zeros) are included: these are
  the eigenvalues of the interconnected state matrix.
- Original loop: roots of ``d_P d_C + n_P n_C`` (1 + P̂C = 0).
- Small gain: ``H = −(Q + CP̂)(1 + CP̂)⁻¹`` (eq. 17); with ``P = P̂(1 + Δ)`` the loop is robustly
  stable when H is stable and ``‖Δ‖∞ · ‖H‖∞ < 1``; reported against a stated ``delta_bound``
  and, for each supplied perturbed plant, against its own ``max|P/P̂ − 1|`` on a grid, together
  with ``max|ΔQ|`` (the theorem's ΔQ = 0 condition).

>>> from companion.control.lti import DiscreteTF
>>> from companion.control.dob import stable_inverse
>>> p = DiscreteTF.from_z_inverse([0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215], 0.01)
>>> q = DiscreteTF.from_z_inverse([0.0, 0.4425], [1.0, -0.3679], 0.01)
>>> r = check_design(p, None, stable_inverse(p, q).m, q)
>>> r.minimum_phase, r.nominal_stable, r.original_stable, round(r.h_inf_norm, 3)
(True, True, True, 0.7)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import numpy.typing as npt
import scipy.optimize

from .lti import DiscreteLTI, DiscreteTF, as_tf

__all__ = [
    "DesignChecks",
    "PerturbedCheck",
    "characteristic_polynomial",
    "check_design",
    "cutoff_hz",
    "small_gain_H",
]

FloatArray = npt.NDArray[np.float64]


def _nd(sys: DiscreteLTI | None, dt_s: float) -> tuple[FloatArray, FloatArray]:
    if sys is None:
        return np.zeros(1), np.ones(1)
    t = as_tf(sys)
    if abs(t.dt_s - dt_s) > 1e-12 * dt_s:
        raise ValueError(f"sample time {t.dt_s} s differs from {dt_s} s")
    return t.num, t.den


def characteristic_polynomial(
    p: DiscreteLTI, c: DiscreteLTI | None, m: DiscreteLTI, q: DiscreteLTI
) -> FloatArray:
    """Coefficients (descending powers of z) of ``d_P d_C d_M d_Q (1 − Q + P(C + M))``."""
    dt = p.dt_s
    (np_, dp), (nc, dc), (nm, dm), (nq, dq) = (_nd(s, dt) for s in (p, c, m, q))
    mul = np.polymul
    den_all = mul(mul(dp, dc), mul(dm, dq))
    return np.asarray(
        np.polyadd(
            np.polysub(den_all, mul(mul(nq, dp), mul(dc, dm))),
            mul(mul(np_, dq), np.polyadd(mul(nc, dm), mul(nm, dc))),
        ),
        dtype=float,
    )


def _roots(poly: FloatArray) -> list[complex]:
    nz = np.flatnonzero(np.abs(poly) > 1e-14 * np.max(np.abs(poly)))
    return [complex(r) for r in np.roots(poly[nz[0] :])] if nz.size else []


def small_gain_H(p_hat: DiscreteLTI, c: DiscreteLTI | None, q: DiscreteLTI) -> DiscreteTF:
    """``H = −(Q + CP̂)(1 + CP̂)⁻¹`` (eq. 17), without cancellations."""
    dt = p_hat.dt_s
    (np_, dp), (nc, dc), (nq, dq) = (_nd(s, dt) for s in (p_hat, c, q))
    mul = np.polymul
    num = -1.0 * np.asarray(np.polyadd(mul(nq, mul(dc, dp)), mul(mul(nc, np_), dq)), dtype=float)
    den = mul(dq, np.polyadd(mul(dc, dp), mul(nc, np_)))
    return DiscreteTF(num, den, dt)


def cutoff_hz(sys: DiscreteLTI, *, db: float = -3.0, relative_to_dc: bool = True) -> float:
    """First frequency (Hz) where the gain falls ``|db|`` dB below DC (or below 0 dB when
    ``relative_to_dc`` is False); ``0.0`` if already below at DC, ``nan`` if never.
    """
    ref = abs(sys.dcgain()) if relative_to_dc else 1.0
    target = ref * 10.0 ** (db / 20.0)
    nyq = math.pi / sys.dt_s
    w = np.linspace(0.0, nyq, 20001)
    mag = np.abs(sys.freqresp(w))
    below = np.flatnonzero(mag < target)
    if below.size == 0:
        return math.nan
    i = int(below[0])
    if i == 0:
        return 0.0
    f = lambda x: float(np.abs(sys.freqresp(np.array([x]))[0])) - target  # noqa: E731
    w_c = scipy.optimize.brentq(f, w[i - 1], w[i], xtol=1e-12)
    return float(w_c) / (2.0 * math.pi)


@dataclass(frozen=True)
class PerturbedCheck:
    """Eq. (7) roots for one perturbed plant P, its ``max|Δ|`` and ``max|ΔQ|`` on a grid."""

    name: str
    roots: list[complex]
    stable: bool
    delta_peak: float
    delta_q_peak: float
    small_gain_ok: bool


@dataclass(frozen=True)
class DesignChecks:
    """Everything section 2.3 asks, for one design (P̂, C, M, Q)."""

    p_hat_zeros: list[complex]
    minimum_phase: bool
    inverse_actions: list[str]
    m_stable: bool
    q_strictly_proper: bool
    q_dc_gain: float
    q_cutoff_hz: float
    original_roots: list[complex]
    original_stable: bool
    nominal_roots: list[complex]
    nominal_stable: bool
    h_inf_norm: float
    delta_bound: float
    small_gain_ok: bool
    perturbed: list[PerturbedCheck] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly dict; complex numbers become ``[re, im]``."""

        def conv(v: object) -> object:
            if isinstance(v, complex):
                return [v.real, v.imag]
            if isinstance(v, list):
                return [conv(x) for x in v]
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, float) and not math.isfinite(v):
                return str(v)
            return v

        out = conv(asdict(self))
        assert isinstance(out, dict)
        return out


def _stable(roots: Sequence[complex]) -> bool:
    return all(abs(r) < 1.0 for r in roots)


def check_design(
    p_hat: DiscreteLTI,
    c: DiscreteLTI | None,
    m: DiscreteLTI,
    q: DiscreteLTI,
    *,
    perturbed: Mapping[str, DiscreteLTI] | None = None,
    delta_bound: float = 1.0,
    inverse_actions: Sequence[str] = (),
    n_grid: int = 4000,
) -> DesignChecks:
    """Run the section-2.3 checks. ``c=None``: zero controller (position mode, C absorbed in P).

    ``delta_bound``: the assumed ``‖Δ‖∞`` (dimensionless) for the small-gain verdict;
    ``perturbed``: named plants P for eq. (7); ``inverse_actions``: from ``stable_inverse``.
    """
    zs = [complex(z) for z in p_hat.zeros()]
    H = small_gain_H(p_hat, c, q)
    h_inf = H.hinf_norm()
    nominal = _roots(characteristic_polynomial(p_hat, c, m, q))
    np_, dp = _nd(p_hat, p_hat.dt_s)
    nc, dc = _nd(c, p_hat.dt_s)
    original = _roots(np.polyadd(np.polymul(dp, dc), np.polymul(nc, np_)))
    w = np.linspace(0.0, math.pi / p_hat.dt_s, n_grid)
    ph, qh = p_hat.freqresp(w), q.freqresp(w)
    checks = []
    for name, p in (perturbed or {}).items():
        roots = _roots(characteristic_polynomial(p, c, m, q))
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.abs(p.freqresp(w) / ph - 1.0)
        delta = delta[np.isfinite(delta)]
        d_peak = float(np.max(delta)) if delta.size else math.inf
        dq = np.abs((p.freqresp(w) / ph - 1.0) * qh)
        dq = dq[np.isfinite(dq)]
        checks.append(
            PerturbedCheck(
                name=name,
                roots=roots,
                stable=_stable(roots),
                delta_peak=d_peak,
                delta_q_peak=float(np.max(dq)) if dq.size else math.inf,
                small_gain_ok=bool(math.isfinite(h_inf) and d_peak * h_inf < 1.0),
            )
        )
    qt = as_tf(q)
    return DesignChecks(
        p_hat_zeros=zs,
        minimum_phase=all(abs(z) < 1.0 for z in zs),
        inverse_actions=list(inverse_actions),
        m_stable=m.is_stable(),
        q_strictly_proper=qt.strictly_proper,
        q_dc_gain=qt.dcgain(),
        q_cutoff_hz=cutoff_hz(qt),
        original_roots=original,
        original_stable=_stable(original),
        nominal_roots=nominal,
        nominal_stable=_stable(nominal),
        h_inf_norm=h_inf,
        delta_bound=float(delta_bound),
        small_gain_ok=bool(math.isfinite(h_inf) and h_inf * delta_bound < 1.0),
        perturbed=checks,
    )
