"""A physics-structured predictor of the release disturbance, fitted from a few drops.

Why this shape
--------------
Dropping a payload of mass m from a hovering vehicle removes the force m·g that the hover
thrust was carrying and lightens the vehicle; both scale with m, and for payloads well below
the vehicle's mass the equivalent input disturbance of the DOB channel (the label,
:mod:`companion.predictor.labels`) is, to first order, proportional to m with a shape in time
that belongs to the vehicle and its release mechanism (how fast the payload leaves, how the
autopilot's loop answers in position mode). So::

    d_p(m, k) = Σ_{j=1..p} b_j(k) · (m / m_ref)^j        (no constant: no payload, no change)

with the basis b_j learned from the drops by least squares (p = 1: one shape scaled by mass;
p = 2 adds the second-order effect of the lighter vehicle). Three drops at three masses fix
b_1 with two degrees of freedom to spare, and the order is chosen by leave-one-out: each drop is
predicted from the others, which is the error at a mass not flown; the order with the lower
mean leave-one-out error wins (ties go to the lower order). The LSTM of the paper needs tens of
drops; this needs three (docs/fit-your-vehicle.md has the numbers).

The file (``.npz``) holds ``basis`` (p, n_steps), ``masses_kg`` (the drops it was fitted on)
and a ``meta`` JSON string; :func:`release_model_hash` is a SHA-256 over the arrays and the
canonical meta, stable across re-saves, like the LSTM's :func:`weights_hash`. The object
answers the same calls as :class:`~companion.predictor.inference.Predictor` (``predict``,
``check_mass``, ``mass_range_kg``, ``weights_hash``, ``mode``), so the learning-signal provider
and its cache take either. numpy only: the daemon loads it.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.atomic import atomic_write_bytes
from companion.errors import OutOfRangeError
from companion.predictor.inference import MASS_TOLERANCE_KG, Predictor

__all__ = [
    "ReleaseMeta",
    "ReleaseModel",
    "fit_release_model",
    "leave_one_out",
    "load_predictor",
    "release_model_hash",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

#: Ridge weight of the least-squares fit, relative to the regressors' scale (keeps p = 2 on
#: two nearly collinear masses finite; far below the label noise otherwise).
_RIDGE = 1e-6


@dataclass(frozen=True, slots=True)
class ReleaseMeta:
    """What the basis means. mass_ref_kg: the mass unit of the polynomial, kg. order: p.
    mass_min_kg, mass_max_kg: the masses served (others refused), kg. n_steps, dt_s: the
    sequence. mode: ``thrust`` or ``position`` (the DOB channel of the labels)."""

    mass_ref_kg: float
    order: int
    mass_min_kg: float
    mass_max_kg: float
    n_steps: int
    dt_s: float
    mode: str
    kind: str = "release-model"

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def _regressors(masses_kg: FloatArray, order: int, mass_ref_kg: float) -> FloatArray:
    x = np.asarray(masses_kg, dtype=np.float64).reshape(-1, 1) / mass_ref_kg
    return np.hstack([x ** (j + 1) for j in range(order)])


def _solve(masses_kg: FloatArray, labels: FloatArray, order: int, mass_ref_kg: float) -> FloatArray:
    X = _regressors(masses_kg, order, mass_ref_kg)
    gram = X.T @ X
    H = np.asarray(gram + _RIDGE * float(np.trace(gram)) / order * np.eye(order), dtype=np.float64)
    return np.asarray(np.linalg.solve(H, X.T @ labels), dtype=np.float64)


def release_model_hash(basis: FloatArray, masses_kg: FloatArray, meta: ReleaseMeta) -> str:
    """SHA-256 (hex) over the arrays (dtype, shape, bytes) and the canonical meta JSON."""
    h = hashlib.sha256()
    for name, arr in (("basis", basis), ("masses_kg", masses_kg)):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(meta.to_json().encode())
    return h.hexdigest()


class ReleaseModel:
    """``d_p(m, k) = Σ_j basis[j, k]·(m/m_ref)^(j+1)``; refuses masses outside the meta's range."""

    def __init__(self, basis: FloatArray, masses_kg: FloatArray, meta: ReleaseMeta) -> None:
        basis = np.atleast_2d(np.asarray(basis, dtype=np.float64))
        if basis.shape != (meta.order, meta.n_steps):
            raise ValueError(
                f"release model: basis has shape {basis.shape}, meta says "
                f"({meta.order}, {meta.n_steps})"
            )
        if not np.all(np.isfinite(basis)):
            raise ValueError("release model: basis is not finite")
        self.basis = basis
        self.masses_kg = np.asarray(masses_kg, dtype=np.float64).reshape(-1)
        self.meta = meta
        self.weights_hash = release_model_hash(self.basis, self.masses_kg, meta)

    @property
    def mode(self) -> str:
        return self.meta.mode

    @property
    def mass_range_kg(self) -> tuple[float, float]:
        return (self.meta.mass_min_kg, self.meta.mass_max_kg)

    def check_mass(self, mass_kg: float) -> None:
        lo, hi = self.mass_range_kg
        if not (lo - MASS_TOLERANCE_KG <= mass_kg <= hi + MASS_TOLERANCE_KG):
            raise OutOfRangeError(
                f"payload mass {mass_kg:.4f} kg is outside the release model's range "
                f"[{lo:.4f}, {hi:.4f}] kg (fitted on "
                + ", ".join(f"{m:.3f}" for m in self.masses_kg)
                + " kg)"
            )

    def predict_unchecked(self, mass_kg: float) -> FloatArray:
        """d_p for ``mass_kg`` without the range check (leave-one-out, tests)."""
        x = _regressors(np.array([mass_kg]), self.meta.order, self.meta.mass_ref_kg)[0]
        out: FloatArray = x @ self.basis
        return out

    def predict(self, mass_kg: float) -> FloatArray:
        """d_p sequence (n_steps,) after the release of ``mass_kg`` kg, DOB-channel units."""
        self.check_mass(mass_kg)
        return self.predict_unchecked(mass_kg)

    def scaled(self, factor: float) -> ReleaseModel:
        """The same model with every prediction times ``factor`` (a deliberately wrong model:
        factor 0.7 predicts for each mass the disturbance of a 30 % lighter payload at p = 1)."""
        return ReleaseModel(self.basis * factor, self.masses_kg, self.meta)

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(
            buf, basis=self.basis, masses_kg=self.masses_kg, meta=np.array(self.meta.to_json())
        )
        return buf.getvalue()

    def save(self, path: Path) -> None:
        """Write ``path`` (.npz) atomically."""
        atomic_write_bytes(Path(path), self.to_bytes())

    @classmethod
    def load(cls, path: Path) -> ReleaseModel:
        with np.load(Path(path), allow_pickle=False) as data:
            meta = ReleaseMeta(**json.loads(str(data["meta"])))
            return cls(np.asarray(data["basis"]), np.asarray(data["masses_kg"]), meta)


def leave_one_out(
    masses_kg: FloatArray, labels: FloatArray, order: int, mass_ref_kg: float
) -> list[dict[str, float]]:
    """Each drop predicted from the others: ``[{"mass_kg", "rel_err"}]`` with
    ``rel_err = ‖d_p − label‖₂ / ‖label‖₂`` (empty when fewer than order + 1 drops)."""
    masses = np.asarray(masses_kg, dtype=np.float64)
    out: list[dict[str, float]] = []
    if masses.size < order + 1:
        return out
    for i in range(masses.size):
        keep = np.arange(masses.size) != i
        basis = _solve(masses[keep], labels[keep], order, mass_ref_kg)
        pred = _regressors(masses[i : i + 1], order, mass_ref_kg)[0] @ basis
        den = float(np.linalg.norm(labels[i])) or 1.0
        out.append(
            {"mass_kg": float(masses[i]), "rel_err": float(np.linalg.norm(pred - labels[i]) / den)}
        )
    return out


def fit_release_model(
    masses_kg: FloatArray,
    labels: FloatArray,
    *,
    dt_s: float,
    mode: str,
    mass_range_kg: tuple[float, float],
    max_order: int = 2,
) -> tuple[ReleaseModel, dict[str, Any]]:
    """Fit the basis to ``labels`` (N, n_steps) of drops at ``masses_kg`` (N,), choosing the
    order p ≤ ``max_order`` by leave-one-out; returns the model and a report (per order: the
    leave-one-out errors and their mean; the chosen order; the in-sample errors)."""
    masses = np.asarray(masses_kg, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] != masses.size or masses.size == 0:
        raise ValueError(f"labels {y.shape} do not match masses {masses.shape}")
    if np.any(masses <= 0.0):
        raise ValueError("every drop needs a mass > 0")
    m_ref = float(np.max(masses))
    orders: dict[str, Any] = {}
    best, best_err = 1, np.inf
    for p in range(1, max_order + 1):
        if masses.size < p + 1:
            break
        loo = leave_one_out(masses, y, p, m_ref)
        mean = float(np.mean([r["rel_err"] for r in loo]))
        orders[str(p)] = {"leave_one_out": loo, "mean_rel_err": mean}
        if mean < best_err * (1.0 - 1e-3):  # a higher order must be better, not equal
            best, best_err = p, mean
    lo, hi = mass_range_kg
    meta = ReleaseMeta(
        mass_ref_kg=m_ref,
        order=best,
        mass_min_kg=float(lo),
        mass_max_kg=float(hi),
        n_steps=int(y.shape[1]),
        dt_s=float(dt_s),
        mode=str(mode),
    )
    model = ReleaseModel(_solve(masses, y, best, m_ref), masses, meta)
    fit = [
        float(
            np.linalg.norm(model.predict_unchecked(float(m)) - y[i]) / (np.linalg.norm(y[i]) or 1)
        )
        for i, m in enumerate(masses)
    ]
    report = {
        "kind": "release-model",
        "order": best,
        "orders": orders,
        "in_sample_rel_err": fit,
        "masses_kg": masses.tolist(),
        "mass_range_kg": [float(lo), float(hi)],
    }
    _LOG.info("release model: order %d, leave-one-out mean %.3g", best, best_err)
    return model, report


def load_predictor(path: Path | None) -> Predictor | ReleaseModel:
    """A predictor file of either kind: a release model (``basis`` array) or LSTM weights
    (``None``: the shipped LSTM weights)."""
    if path is None:
        return Predictor.load(None)
    with np.load(Path(path), allow_pickle=False) as data:
        is_release = "basis" in data.files
    return ReleaseModel.load(Path(path)) if is_release else Predictor.load(Path(path))
