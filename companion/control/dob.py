"""Standard and hybrid disturbance observers (paper eqs. 2–5, 8 and Algorithm 1).

Signals per sample k (ARCHITECTURE.md): ``d̂_o = M{z} − Q{u_a2}``, ``d̂_a = limit(d̂_o + d̂_l)``,
``u_a2 = u_a1 − d̂_a``. Q is strictly proper, so ``Q{u_a2}(k)`` comes from Q's state
(:meth:`~companion.control.lti.DiscreteTF.output`) and Q is advanced with the ``u_a2`` that
was actually produced (after limiting) — no algebraic loop.

``M = Q·P̂⁻¹`` (eq. 8) must be causal and stable. :func:`stable_inverse` builds it:

- zeros of P̂ within ``unit_circle_margin`` of the unit circle are dropped, the gain corrected so
  P̂(1) is unchanged;
- zeros further outside are reflected to ``1/z̄`` (default, ``zero_method="reflect"``; for a real
  zero this is an all-pass change, magnitude on the unit circle preserved, ZPETC without the
  preview) or dropped (``zero_method="drop"``), keeping P̂(1);
- if Q's relative degree is below max(1, rel. degree of the approximate P̂), Q is extended by
  a delay ``z⁻ᵏ`` (``properness="delay"``) or by k unit-DC-gain first-order poles at
  ``extra_pole`` (``properness="poles"``) and the *same* Q is returned for the DOB, so that
  ``M = Q·P̂ₐ⁻¹`` still holds exactly.

Every step taken is listed in :attr:`InverseDesign.actions`.

Paper note: eq. (34) prints ``M = (1 − 1.408z⁻¹ + 0.4215z⁻²)/(0.4958z⁻¹ − 0.4827z⁻²)``, which is
P̂⁻¹ (improper, a one-step preview), not ``Q·P̂⁻¹`` as eq. (8) defines; here M is always
``Q·P̂ₐ⁻¹``.

>>> from companion.control.lti import DiscreteTF
>>> p = DiscreteTF.from_z_inverse([0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215], 0.01)
>>> q = DiscreteTF.from_z_inverse([0.0, 0.4425], [1.0, -0.3679], 0.01)
>>> inv = stable_inverse(p, q)
>>> inv.actions
['P̂ is minimum phase (zeros [0.9736]); exact inverse', 'M = Q·P̂⁻¹ is proper (relative degree 0)']
>>> dob = StandardDOB(m=inv.m, q=inv.q)
>>> dob.step(0.0, 0.0).d_hat_a
0.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from companion.errors import DesignError

from .lti import DiscreteLTI, DiscreteTF, as_tf

__all__ = [
    "DobLimits",
    "DobSample",
    "HybridDOB",
    "InverseDesign",
    "StandardDOB",
    "stable_inverse",
]


def _fmt(z: complex) -> str:
    return f"{z.real:.4g}" if abs(z.imag) < 1e-12 else f"{z.real:.4g}{z.imag:+.4g}j"


@dataclass(frozen=True)
class InverseDesign:
    """Result of :func:`stable_inverse`.

    ``m``: causal stable M = Q·P̂ₐ⁻¹; ``q``: the Q to run with it (possibly extended);
    ``p_hat_approx``: P̂ₐ, the model actually inverted; ``actions``: what was done.
    """

    m: DiscreteTF
    q: DiscreteTF
    p_hat_approx: DiscreteTF
    actions: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly summary (z⁻¹ coefficient lists)."""
        return {
            "m": {"num": self.m.num.tolist(), "den": self.m.den.tolist()},
            "q": {"num": self.q.num.tolist(), "den": self.q.den.tolist()},
            "p_hat_approx": {
                "num": self.p_hat_approx.num.tolist(),
                "den": self.p_hat_approx.den.tolist(),
            },
            "actions": list(self.actions),
        }


def stable_inverse(
    p_hat: DiscreteLTI,
    q: DiscreteLTI,
    *,
    unit_circle_margin: float = 0.01,
    zero_method: Literal["reflect", "drop"] = "reflect",
    properness: Literal["delay", "poles"] = "delay",
    extra_pole: float = 0.0,
    tol: float = 1e-8,
) -> InverseDesign:
    """Causal, stable ``M = Q·P̂ₐ⁻¹`` with P̂ₐ a minimum-phase approximation of ``p_hat``.

    ``unit_circle_margin`` in [0, 1): zeros with ``1 − margin ≤ |z| ≤ 1 + margin`` are dropped
    (such a zero would be a barely damped pole of M). The default 0.01 keeps the paper's
    zero at 0.9736, which gives M a slow pole at 0.9736 almost cancelled by its zero (P̂'s pole)
    at 0.9763. ``extra_pole`` in [0, 1): pole of the first-order
    factors ``(1 − a)/(z − a)`` appended to Q when ``properness="poles"``. Raises
    :class:`~companion.errors.DesignError` if P̂ has a zero at z = 1 (no DC inverse) or Q is
    unstable.
    """
    p = as_tf(p_hat).minreal(tol)
    qq = as_tf(q)
    dt = p.dt_s
    if not qq.is_stable():
        raise DesignError(f"Q is unstable (poles {qq.poles().tolist()})")
    actions: list[str] = []
    num = p.num[np.flatnonzero(p.num)[0] :]
    gain = complex(num[0])
    kept: list[complex] = []
    zeros = p.zeros()
    if np.any(np.abs(zeros - 1.0) < tol):
        raise DesignError("P̂ has a zero at z = 1 (zero DC gain): no stable inverse keeps DC")
    bad = [z for z in zeros if abs(z) >= 1.0 - unit_circle_margin]
    if not bad:
        listed = ", ".join(_fmt(z) for z in zeros) or "none"
        actions.append(f"P̂ is minimum phase (zeros [{listed}]); exact inverse")
    for z in zeros:
        r = abs(z)
        if r < 1.0 - unit_circle_margin:
            kept.append(complex(z))
        elif r <= 1.0 + unit_circle_margin or zero_method == "drop":
            gain *= 1.0 - z
            where = "near/on" if r <= 1.0 + unit_circle_margin else "outside"
            actions.append(
                f"dropped zero {_fmt(z)} (|z|={r:.4g}, {where} the unit circle), "
                f"gain ×{_fmt(1.0 - z)} keeps P̂(1)"
            )
        else:
            zr = 1.0 / np.conj(z)
            gain *= (1.0 - z) / (1.0 - zr)
            kept.append(complex(zr))
            actions.append(
                f"reflected zero {_fmt(z)} (|z|={r:.4g}) to 1/z̄ = {_fmt(zr)}, "
                f"gain ×{_fmt((1.0 - z) / (1.0 - zr))} keeps P̂(1)"
            )
    pa_num = np.real(gain * np.poly(kept)) if kept else np.array([gain.real])
    p_a = DiscreteTF(pa_num, p.den, dt)
    r_pa = p.den.size - 1 - (pa_num.size - 1)
    r_q = qq.relative_degree
    need = max(1, r_pa)
    if r_q < need:
        k = need - r_q
        if properness == "delay":
            ext = DiscreteTF([1.0], [1.0] + [0.0] * k, dt)
            actions.append(
                f"Q relative degree {r_q} < {need}: appended delay z^-{k} to Q (and so to M)"
            )
        else:
            a = float(extra_pole)
            ext = DiscreteTF([(1.0 - a) ** k], np.poly([a] * k), dt)
            actions.append(
                f"Q relative degree {r_q} < {need}: appended {k} pole(s) at {a:g} with unit DC "
                "gain to Q (and so to M)"
            )
        qq = as_tf(qq.series(ext))
    qn = qq.num[np.flatnonzero(qq.num)[0] :]
    m = DiscreteTF(np.polymul(qn, p.den), np.polymul(qq.den, pa_num), dt).minreal(tol)
    if not m.is_stable():
        raise DesignError(f"M is unstable (poles {m.poles().tolist()})")
    actions.append(f"M = Q·P̂⁻¹ is proper (relative degree {m.relative_degree})")
    return InverseDesign(m=m, q=qq, p_hat_approx=p_a, actions=actions)


@dataclass(frozen=True)
class DobLimits:
    """Limits on ``d̂_a`` in DOB-channel units: magnitude ``max_abs`` and slew ``max_rate_per_s``
    (units per second). ``inf`` disables a limit.
    """

    max_abs: float = math.inf
    max_rate_per_s: float = math.inf

    def __post_init__(self) -> None:
        if not self.max_abs > 0.0 or not self.max_rate_per_s > 0.0:
            raise ValueError(f"limits must be > 0, got {self}")


class DobSample(NamedTuple):
    """One DOB sample (DOB-channel units); ``limited`` is True when a limit clipped ``d̂_a``."""

    u_a1: float
    u_a2: float
    d_hat_o: float
    d_hat_l: float
    d_hat_a: float
    limited: bool


class StandardDOB:
    """Standard DOB, eqs. (2)–(5), with magnitude and rate limits on ``d̂_a``.

    ``m``: M (causal, SISO); ``q``: Q (strictly proper, SISO); both are copied into
    transfer-function form with zero state. ``dt_s``: sample time in seconds (default: M's;
    must agree with M and Q).
    """

    def __init__(
        self,
        *,
        m: DiscreteLTI,
        q: DiscreteLTI,
        limits: DobLimits | None = None,
        dt_s: float | None = None,
    ) -> None:
        self.m = as_tf(m)
        self.q = as_tf(q)
        if not self.q.strictly_proper:
            raise DesignError("Q must be strictly proper (its output is needed before its input)")
        self.dt_s = self.m.dt_s if dt_s is None else float(dt_s)
        for name, blk in (("M", self.m), ("Q", self.q)):
            if not math.isclose(blk.dt_s, self.dt_s, rel_tol=1e-12):
                raise ValueError(f"{name} has dt_s={blk.dt_s} s, DOB runs at {self.dt_s} s")
        self.limits = limits or DobLimits()
        self._max_abs = float(self.limits.max_abs)
        self._max_step = float(self.limits.max_rate_per_s) * self.dt_s
        self._prev = 0.0

    def _learning(self) -> float:
        return 0.0

    def step(self, z_m: float, u_a1: float) -> DobSample:
        """One sample: measured altitude ``z_m`` (m) and baseline output ``u_a1``."""
        d_o = self.m.step(z_m) - self.q.output()
        d_l = self._learning()
        d = d_o + d_l
        limited = False
        prev = self._prev
        if d > prev + self._max_step:
            d, limited = prev + self._max_step, True
        elif d < prev - self._max_step:
            d, limited = prev - self._max_step, True
        if d > self._max_abs:
            d, limited = self._max_abs, True
        elif d < -self._max_abs:
            d, limited = -self._max_abs, True
        self._prev = d
        u_a2 = u_a1 - d
        self.q.update(u_a2)
        return DobSample(u_a1, u_a2, d_o, d_l, d, limited)

    def observe(self, z_m: float, u_applied: float) -> float:
        """Estimate without acting: ``d̂_o = M{z} − Q{u}`` with ``u`` the command actually
        applied (Q advanced with it); no limiter, no learning signal. For a DOB that is off
        but whose estimate is wanted (the release check)."""
        d_o = self.m.step(z_m) - self.q.output()
        self.q.update(u_applied)
        return d_o

    def reset(self) -> None:
        """Zero all filter states and the rate limiter."""
        self.m.reset()
        self.q.reset()
        self._prev = 0.0

    def reset_steady_state(self, z0_m: float, u0: float) -> float:
        """Start at the equilibrium of constant ``z = z0_m`` and ``u_a2 = u0``.

        M is set to its equilibrium for input ``z0_m``, Q for input ``u0``; the rate limiter
        starts at the resulting ``d̂_o = M(1)·z0 − Q(1)·u0``, which is returned. It is zero when
        P̂(1)·u0 = z0 (e.g. thrust mode in hover: u0 = 0 and M(1) = 0 because P̂ integrates), so
        enabling the DOB in hover causes no transient; otherwise it is the DOB's estimate of the
        model's DC error, which it then compensates.
        """
        self.m.reset_steady_state(z0_m)
        self.q.reset_steady_state(u0)
        d0 = self.m.dcgain() * z0_m - self.q.dcgain() * u0
        self._prev = max(-self._max_abs, min(self._max_abs, d0))
        return d0


class HybridDOB(StandardDOB):
    """Standard DOB plus the offline learning signal ``d̂_l`` (Algorithm 1).

    :meth:`load_learning_signal` stores ``d̂_l`` (one value per sample, DOB-channel units);
    :meth:`start_learning_signal` at the drop instant makes the next :meth:`step` use sample 0,
    then 1, ...; after the last sample ``d̂_l = 0``.
    """

    def __init__(
        self,
        *,
        m: DiscreteLTI,
        q: DiscreteLTI,
        limits: DobLimits | None = None,
        dt_s: float | None = None,
    ) -> None:
        super().__init__(m=m, q=q, limits=limits, dt_s=dt_s)
        self._dl: list[float] = []
        self._idx = 0
        self._playing = False

    def load_learning_signal(self, d_l: npt.ArrayLike) -> None:
        """Store the learning signal (1-D, finite); stops any signal playing."""
        arr = np.asarray(d_l, dtype=float).ravel()
        if not np.all(np.isfinite(arr)):
            raise ValueError("learning signal contains non-finite values")
        self._dl = [float(v) for v in arr]
        self._idx = 0
        self._playing = False

    def start_learning_signal(self) -> None:
        """Start playing from sample 0 at the next :meth:`step` (the drop instant)."""
        self._idx = 0
        self._playing = True

    def stop_learning_signal(self) -> None:
        """Stop playing; ``d̂_l = 0`` from the next step."""
        self._playing = False

    def skip_learning_samples(self, n: int) -> None:
        """Advance the learning signal by ``n`` samples without playing them.

        For samples that never reached the loop (a lost or superseded mocap frame): d̂_l is
        indexed by time since the drop, so the next :meth:`step` plays the sample due now.
        """
        if n < 0:
            raise ValueError("cannot skip a negative number of samples")
        if self._playing:
            self._idx = min(len(self._dl), self._idx + n)

    @property
    def learning_index(self) -> int:
        """Index of the next learning sample (equals the length when finished)."""
        return self._idx

    @property
    def learning_active(self) -> bool:
        """True while samples remain to be played."""
        return self._playing and self._idx < len(self._dl)

    def _learning(self) -> float:
        if not self._playing:
            return 0.0
        i = self._idx
        if i >= len(self._dl):
            return 0.0
        self._idx = i + 1
        return self._dl[i]

    def reset(self) -> None:
        """Zero the filters and stop the learning signal."""
        super().reset()
        self._playing = False
        self._idx = 0
