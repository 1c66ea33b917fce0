"""Torch-free LSTM inference: mass (kg) → predicted disturbance d_p (DOB-channel units).

This module must never import torch (the daemon and ``companion precompute`` load it on the
vehicle). It re-implements ``torch.nn.LSTM`` (one layer, batch-first) followed by
``torch.nn.Linear(H, 1)`` in float64 numpy, with torch's gate order i, f, g, o and both biases::

    gates = W_ih x_k + b_ih + W_hh h_{k-1} + b_hh        (4H)
    i, f, g, o = σ(gates[0:H]), σ(gates[H:2H]), tanh(gates[2H:3H]), σ(gates[3H:4H])
    c_k = f ⊙ c_{k-1} + i ⊙ g,   h_k = o ⊙ tanh(c_k),   y_k = W_fc h_k + b_fc

with h_0 = c_0 = 0. Input encoding (Fig. 11's "payload weight discretised into a time
series"): ``s_m(k) = m / capacity_kg`` for every step k. The output is multiplied by
``output_scale``; with ``decimation > 1`` the LSTM runs on every ``decimation``-th sample and
the sequence is linearly interpolated back to the full rate.

>>> import numpy as np
>>> from companion.predictor.weights_io import PredictorMeta, PredictorWeights
>>> H = 2
>>> w = PredictorWeights(weight_ih=np.zeros((8, 1)), weight_hh=np.zeros((8, 2)),
...     bias_ih=np.zeros(8), bias_hh=np.zeros(8), fc_weight=np.zeros((1, 2)),
...     fc_bias=np.array([0.5]), meta=PredictorMeta(mass_min_kg=0.02, mass_max_kg=0.19,
...     capacity_kg=0.19, output_scale=2.0, n_steps=5, dt_s=0.01))
>>> Predictor(w).predict(0.1).tolist()
[1.0, 1.0, 1.0, 1.0, 1.0]
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from companion.errors import OutOfRangeError
from companion.predictor.weights_io import PredictorWeights, load_weights, weights_hash

__all__ = ["MASS_TOLERANCE_KG", "MassPredictor", "Predictor", "lstm_forward"]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]
MASS_TOLERANCE_KG = 1e-9


class MassPredictor(Protocol):
    """What the learning-signal provider needs of a predictor (the LSTM :class:`Predictor` or
    the :class:`~companion.predictor.release_model.ReleaseModel`)."""

    weights_hash: str

    @property
    def mode(self) -> str: ...

    @property
    def mass_range_kg(self) -> tuple[float, float]: ...

    def check_mass(self, mass_kg: float) -> None: ...

    def predict(self, mass_kg: float) -> FloatArray: ...


def _sigmoid(x: FloatArray) -> FloatArray:
    out: FloatArray = 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic
    return out


def lstm_forward(weights: PredictorWeights, x: FloatArray) -> FloatArray:
    """Network output (before ``output_scale``) for inputs ``x`` of shape (B, T, I) → (B, T)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3:
        raise ValueError(f"x must have shape (batch, steps, inputs), got {x.shape}")
    n_batch, n_t, _ = x.shape
    h_size = weights.hidden_size
    w_hh_t = weights.weight_hh.T
    pre = x @ weights.weight_ih.T + (weights.bias_ih + weights.bias_hh)  # (B, T, 4H)
    h = np.zeros((n_batch, h_size))
    c = np.zeros((n_batch, h_size))
    hs = np.empty((n_batch, n_t, h_size))
    for k in range(n_t):
        gates = pre[:, k, :] + h @ w_hh_t
        i = _sigmoid(gates[:, :h_size])
        f = _sigmoid(gates[:, h_size : 2 * h_size])
        g = np.tanh(gates[:, 2 * h_size : 3 * h_size])
        o = _sigmoid(gates[:, 3 * h_size :])
        c = f * c + i * g
        h = o * np.tanh(c)
        hs[:, k, :] = h
    y: FloatArray = (hs @ weights.fc_weight.T)[..., 0] + weights.fc_bias[0]
    return y


class Predictor:
    """Mass → d_p sequence, refusing masses outside the trained range.

    weights: exported weights (:func:`companion.predictor.weights_io.load_weights`).
    """

    def __init__(self, weights: PredictorWeights) -> None:
        weights.validate()
        self.weights = weights
        self.meta = weights.meta
        self.weights_hash = weights_hash(weights)

    @classmethod
    def load(cls, path: Path | None = None) -> Predictor:
        """Load from an ``.npz`` (default: the weights shipped in the package)."""
        return cls(load_weights(path))

    @property
    def mode(self) -> str:
        """The DOB channel (``thrust``/``position``) the training labels were made in."""
        return self.meta.mode

    @property
    def mass_range_kg(self) -> tuple[float, float]:
        """Trained mass range (min, max), kg."""
        return (self.meta.mass_min_kg, self.meta.mass_max_kg)

    def check_mass(self, mass_kg: float) -> None:
        """Raise :class:`OutOfRangeError` if ``mass_kg`` lies outside the trained range."""
        lo, hi = self.mass_range_kg
        if not (lo - MASS_TOLERANCE_KG <= mass_kg <= hi + MASS_TOLERANCE_KG):
            raise OutOfRangeError(
                f"payload mass {mass_kg:.4f} kg is outside the predictor's trained range "
                f"[{lo:.4f}, {hi:.4f}] kg; refusing to extrapolate"
            )

    def encode(self, masses_kg: FloatArray) -> FloatArray:
        """Network input (B, T_lstm, 1) for masses (B,) kg: constant ``m / capacity``."""
        m = np.asarray(masses_kg, dtype=np.float64).reshape(-1, 1, 1)
        return np.broadcast_to(m / self.meta.capacity_kg, (m.shape[0], self.meta.n_lstm_steps, 1))

    def upsample(self, y: FloatArray) -> FloatArray:
        """(B, T_lstm) network outputs → (B, n_steps) scaled d_p at ``dt_s``."""
        meta = self.meta
        y = np.asarray(y, dtype=np.float64) * meta.output_scale
        if meta.decimation == 1:
            return y
        k_full = np.arange(meta.n_steps, dtype=np.float64)
        k_lstm = np.arange(y.shape[1], dtype=np.float64) * meta.decimation
        return np.stack([np.interp(k_full, k_lstm, row) for row in y])

    def predict_batch(self, masses_kg: FloatArray) -> FloatArray:
        """d_p sequences (B, n_steps) for masses (B,) kg, DOB-channel units."""
        masses = np.asarray(masses_kg, dtype=np.float64).reshape(-1)
        for m in masses:
            self.check_mass(float(m))
        return self.upsample(lstm_forward(self.weights, self.encode(masses)))

    def predict(self, mass_kg: float) -> FloatArray:
        """d_p sequence (n_steps,) after release for a payload of ``mass_kg`` kg."""
        out: FloatArray = self.predict_batch(np.array([mass_kg]))[0]
        _LOG.debug("predicted d_p for %.4f kg: peak %.4g", mass_kg, float(np.abs(out).max()))
        return out
