"""Recursive least squares with forgetting, ARX fitting, order selection, VAF and NRMSE.

The paper identifies the position loop P̂ "using a recursive least square-based algorithm"
(section 4.1, ref. [34]).  ARX model, ``nk ≥ 0`` samples of input delay::

    y(k) = −a1 y(k−1) − … − a_na y(k−na) + b1 u(k−nk) + … + b_nb u(k−nk−nb+1) + e(k)

i.e. ``P̂(z⁻¹) = z^{-nk} (b1 + b2 z⁻¹ + …) / (1 + a1 z⁻¹ + …)``.  With ``forgetting = 1`` and
the default diffuse start (``P0 = 1e8·I``) the RLS estimate equals batch least squares
(``numpy.linalg.lstsq``) to ~1e-8 relative.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> u = rng.standard_normal(400)
>>> y = np.zeros(400)
>>> for k in range(2, 400):
...     y[k] = 1.408 * y[k - 1] - 0.4215 * y[k - 2] + 0.4958 * u[k - 1] - 0.4827 * u[k - 2]
>>> m = fit_arx(u, y, na=2, nb=2, nk=1)
>>> np.round(m.a, 4).tolist(), np.round(m.b, 4).tolist()
([-1.408, 0.4215], [0.4958, -0.4827])
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .lti import DiscreteTF

__all__ = [
    "ArxModel",
    "OrderChoice",
    "RecursiveLeastSquares",
    "arx_regressors",
    "fit_arx",
    "fit_arx_segments",
    "nrmse",
    "select_order",
    "vaf",
]

Array = NDArray[np.float64]


class RecursiveLeastSquares:
    """Exponentially weighted RLS for ``y(k) = φ(k)ᵀ θ + e(k)``.

    n_params: int ≥ 1.  forgetting: λ in (0, 1] (1: no forgetting; memory ≈ 1/(1 − λ)
    samples).  p0: initial covariance scale (large = diffuse prior).
    """

    def __init__(self, *, n_params: int, forgetting: float = 1.0, p0: float = 1e8) -> None:
        if n_params < 1 or not 0.0 < forgetting <= 1.0 or p0 <= 0.0:
            raise ValueError("need n_params ≥ 1, forgetting in (0, 1], p0 > 0")
        self.forgetting = float(forgetting)
        self.theta: Array = np.zeros(n_params)
        self.P: Array = np.eye(n_params) * float(p0)

    def update(self, phi: ArrayLike, y: float) -> float:
        """One RLS step; returns the a-priori prediction error ``y − φᵀθ``."""
        f = np.asarray(phi, dtype=float).ravel()
        lam = self.forgetting
        Pf = self.P @ f
        gain = Pf / (lam + f @ Pf)
        err = float(y - f @ self.theta)
        self.theta = self.theta + gain * err
        P = (self.P - np.outer(gain, Pf)) / lam
        self.P = (P + P.T) / 2
        return err


def arx_regressors(u: ArrayLike, y: ArrayLike, na: int, nb: int, nk: int) -> tuple[Array, Array]:
    """Regressor matrix Φ (rows φ(k)ᵀ = [−y(k−1)…, u(k−nk)…]) and targets, for k ≥ start."""
    uu, yy = np.asarray(u, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if uu.size != yy.size:
        raise ValueError(f"u has {uu.size} samples, y has {yy.size}")
    start = max(na, nk + nb - 1)
    if na < 0 or nb < 1 or nk < 0 or uu.size <= start + na + nb:
        raise ValueError("need na ≥ 0, nb ≥ 1, nk ≥ 0 and more samples than parameters")
    rows = np.arange(start, yy.size)
    cols = [-yy[rows - i] for i in range(1, na + 1)] + [uu[rows - nk - j] for j in range(nb)]
    return np.column_stack(cols), yy[rows]


@dataclass(frozen=True)
class ArxModel:
    """ARX polynomials: ``a = [a1 … a_na]``, ``b = [b1 … b_nb]``, delay ``nk`` samples."""

    a: Array
    b: Array
    nk: int

    @property
    def na(self) -> int:
        """Number of a-coefficients."""
        return int(self.a.size)

    @property
    def nb(self) -> int:
        """Number of b-coefficients."""
        return int(self.b.size)

    def to_tf(self, dt_s: float) -> DiscreteTF:
        """The model as ``DiscreteTF`` (coefficients in z⁻¹; dt_s in seconds)."""
        num = [0.0] * self.nk + [float(x) for x in self.b]
        den = [1.0] + [float(x) for x in self.a]
        return DiscreteTF.from_z_inverse(num, den, dt_s)

    def simulate(self, u: ArrayLike) -> Array:
        """Free-run (simulation, not one-step prediction) from zero initial conditions."""
        uu = np.asarray(u, dtype=float).ravel()
        y = np.zeros(uu.size)
        for k in range(uu.size):
            acc = 0.0
            for i, ai in enumerate(self.a, start=1):
                if k - i >= 0:
                    acc -= ai * y[k - i]
            for j, bj in enumerate(self.b):
                if k - self.nk - j >= 0:
                    acc += bj * uu[k - self.nk - j]
            y[k] = acc
        return y


def fit_arx(
    u: ArrayLike, y: ArrayLike, na: int, nb: int, nk: int, forgetting: float = 1.0
) -> ArxModel:
    """Fit an ARX model by RLS over the record (forgetting λ in (0, 1])."""
    Phi, target = arx_regressors(u, y, na, nb, nk)
    rls = RecursiveLeastSquares(n_params=na + nb, forgetting=forgetting)
    for phi, t in zip(Phi, target, strict=True):
        rls.update(phi, float(t))
    return ArxModel(a=rls.theta[:na].copy(), b=rls.theta[na:].copy(), nk=nk)


def fit_arx_segments(
    segments: Sequence[tuple[ArrayLike, ArrayLike]], na: int, nb: int, nk: int
) -> ArxModel:
    """Fit one ARX model to several records ``(u, y)`` (e.g. flights): the regressor rows of
    each record are built within it (no row spans two records) and fitted together by RLS."""
    rows = [arx_regressors(u, y, na, nb, nk) for u, y in segments]
    if not rows:
        raise ValueError("no records")
    Phi = np.vstack([r[0] for r in rows])
    target = np.concatenate([r[1] for r in rows])
    rls = RecursiveLeastSquares(n_params=na + nb)
    for phi, t in zip(Phi, target, strict=True):
        rls.update(phi, float(t))
    return ArxModel(a=rls.theta[:na].copy(), b=rls.theta[na:].copy(), nk=nk)


def vaf(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Variance accounted for, percent: ``100·(1 − var(y − ŷ)/var(y))``.

    >>> vaf([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    100.0
    """
    yy, yh = np.asarray(y, dtype=float).ravel(), np.asarray(y_hat, dtype=float).ravel()
    return float(100.0 * (1.0 - np.var(yy - yh) / np.var(yy)))


def nrmse(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Normalised RMS error ``‖y − ŷ‖ / ‖y − mean(y)‖`` (0 is perfect, dimensionless).

    >>> nrmse([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    0.0
    """
    yy, yh = np.asarray(y, dtype=float).ravel(), np.asarray(y_hat, dtype=float).ravel()
    return float(np.linalg.norm(yy - yh) / np.linalg.norm(yy - np.mean(yy)))


@dataclass(frozen=True)
class OrderChoice:
    """Result of :func:`select_order`: the best model and every candidate's held-out VAF (%)."""

    model: ArxModel
    order: tuple[int, int, int]
    holdout_vaf: dict[tuple[int, int, int], float]


def select_order(
    u: ArrayLike,
    y: ArrayLike,
    orders: Iterable[tuple[int, int, int]] | Sequence[tuple[int, int, int]],
    holdout_fraction: float = 0.3,
    forgetting: float = 1.0,
) -> OrderChoice:
    """Pick ``(na, nb, nk)`` by free-run VAF on the last ``holdout_fraction`` of the record.

    Models are fitted on the first part; the simulation runs over the whole input (so the
    hold-out starts from a realistic state) and is scored on the hold-out only.  Ties go to
    the smaller model (fewer parameters) within 0.1 VAF points.
    """
    uu, yy = np.asarray(u, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if not 0.0 < holdout_fraction < 1.0:
        raise ValueError("holdout_fraction must be in (0, 1)")
    split = round(uu.size * (1.0 - holdout_fraction))
    scores: dict[tuple[int, int, int], float] = {}
    models: dict[tuple[int, int, int], ArxModel] = {}
    for na, nb, nk in orders:
        m = fit_arx(uu[:split], yy[:split], na, nb, nk, forgetting)
        sim = m.simulate(uu)
        scores[(na, nb, nk)] = vaf(yy[split:], sim[split:])
        models[(na, nb, nk)] = m
    if not scores:
        raise ValueError("no candidate orders")
    top = max(scores.values())
    ok = [o for o, v in scores.items() if v >= top - 0.1 or not np.isfinite(top)]
    best = min(ok, key=lambda o: (o[0] + o[1], o))
    return OrderChoice(model=models[best], order=best, holdout_vaf=scores)
