"""Exported LSTM predictor weights: a torch-free ``.npz`` file plus its metadata.

The file holds the arrays of one ``torch.nn.LSTM`` layer (``weight_ih``, ``weight_hh``,
``bias_ih``, ``bias_hh``; gate order i, f, g, o as torch stores them) and of the fully connected
output layer (``fc_weight``, ``fc_bias``), plus a ``meta`` entry: a JSON string described by
:class:`PredictorMeta`.

The weights hash (:func:`weights_hash`) is a SHA-256 over the array bytes (in a fixed key
order, with dtype and shape) and the canonical metadata JSON, so it does not depend on zip
timestamps and is what the learning-signal cache keys on.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "ARRAY_KEYS",
    "DEFAULT_WEIGHTS_PATH",
    "PredictorMeta",
    "PredictorWeights",
    "load_weights",
    "save_weights",
    "weights_hash",
]

FloatArray = npt.NDArray[np.float64]

ARRAY_KEYS: tuple[str, ...] = (
    "weight_ih",
    "weight_hh",
    "bias_ih",
    "bias_hh",
    "fc_weight",
    "fc_bias",
)
DEFAULT_WEIGHTS_PATH = Path(__file__).resolve().parent / "weights" / "predictor.npz"


@dataclass(frozen=True, slots=True)
class PredictorMeta:
    """What the network's input and output mean.

    mass_min_kg, mass_max_kg: float in (0, inf), kg — the trained mass range; a request outside
        it is refused (no extrapolation).
    capacity_kg: float in (0, inf), kg — the input encoding is ``s_m(k) = m / capacity_kg``.
    output_scale: float in (0, inf), DOB-channel units — network output times this is d_p.
    n_steps: int ≥ 1 — length of the returned d_p sequence (770 = 7.7 s at 100 Hz).
    dt_s: float in (0, inf), s — sample time of the returned sequence.
    decimation: int ≥ 1 — the LSTM runs on every ``decimation``-th sample and the output is
        linearly interpolated back to ``dt_s`` (1 = full rate).
    mode: ``thrust`` or ``position`` — the DOB channel the labels were made in.
    """

    mass_min_kg: float
    mass_max_kg: float
    capacity_kg: float
    output_scale: float
    n_steps: int
    dt_s: float
    decimation: int = 1
    mode: str = "thrust"
    input_encoding: str = "constant m/capacity over every step"

    @property
    def n_lstm_steps(self) -> int:
        """Number of LSTM steps (the decimated sequence length)."""
        return (self.n_steps - 1) // self.decimation + 1

    def to_json(self) -> str:
        """Canonical JSON (sorted keys)."""
        return json.dumps(asdict(self), sort_keys=True)


@dataclass(frozen=True, slots=True)
class PredictorWeights:
    """One LSTM layer + one fully connected layer, float64 numpy arrays."""

    weight_ih: FloatArray  # (4H, I)
    weight_hh: FloatArray  # (4H, H)
    bias_ih: FloatArray  # (4H,)
    bias_hh: FloatArray  # (4H,)
    fc_weight: FloatArray  # (1, H)
    fc_bias: FloatArray  # (1,)
    meta: PredictorMeta

    @property
    def hidden_size(self) -> int:
        """LSTM hidden size H."""
        return int(self.weight_hh.shape[1])

    def arrays(self) -> dict[str, FloatArray]:
        """The arrays by name, in :data:`ARRAY_KEYS` order."""
        return {k: getattr(self, k) for k in ARRAY_KEYS}

    def validate(self) -> None:
        """Check shapes; the error names the offending array."""
        h = self.hidden_size
        n_in = self.weight_ih.shape[1] if self.weight_ih.ndim == 2 else -1
        expected = {
            "weight_ih": (4 * h, n_in),
            "weight_hh": (4 * h, h),
            "bias_ih": (4 * h,),
            "bias_hh": (4 * h,),
            "fc_weight": (1, h),
            "fc_bias": (1,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"predictor weights: {name} has shape {got}, expected {shape}")


def weights_hash(weights: PredictorWeights) -> str:
    """SHA-256 (hex) over arrays and metadata; stable across re-saves."""
    h = hashlib.sha256()
    for name, arr in weights.arrays().items():
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(weights.meta.to_json().encode())
    return h.hexdigest()


def save_weights(weights: PredictorWeights, path: Path) -> None:
    """Write ``path`` (.npz) atomically (temp file, fsync, ``os.replace``)."""
    weights.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            payload: dict[str, Any] = {"meta": np.array(weights.meta.to_json()), **weights.arrays()}
            np.savez(fh, **payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # shipped/package data: world-readable like any other file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_weights(path: Path | None = None) -> PredictorWeights:
    """Load weights written by :func:`save_weights` (default: the shipped weights)."""
    path = DEFAULT_WEIGHTS_PATH if path is None else Path(path)
    with np.load(path, allow_pickle=False) as data:
        meta = PredictorMeta(**json.loads(str(data["meta"])))
        arrays = {k: np.asarray(data[k], dtype=np.float64) for k in ARRAY_KEYS}
    weights = PredictorWeights(meta=meta, **arrays)
    weights.validate()
    return weights
