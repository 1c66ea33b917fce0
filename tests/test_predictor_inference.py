"""Torch-free predictor inference: encoding, range refusal, no torch on the import path."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from companion.errors import OutOfRangeError
from companion.predictor.inference import Predictor, lstm_forward
from companion.predictor.weights_io import (
    DEFAULT_WEIGHTS_PATH,
    PredictorMeta,
    PredictorWeights,
    load_weights,
    save_weights,
    weights_hash,
)


def _random_weights(hidden: int = 4, n_steps: int = 20, decimation: int = 1) -> PredictorWeights:
    rng = np.random.default_rng(3)
    return PredictorWeights(
        weight_ih=rng.normal(size=(4 * hidden, 1)),
        weight_hh=rng.normal(size=(4 * hidden, hidden)) * 0.5,
        bias_ih=rng.normal(size=4 * hidden),
        bias_hh=rng.normal(size=4 * hidden),
        fc_weight=rng.normal(size=(1, hidden)),
        fc_bias=rng.normal(size=1),
        meta=PredictorMeta(
            mass_min_kg=0.02,
            mass_max_kg=0.19,
            capacity_kg=0.19,
            output_scale=0.1,
            n_steps=n_steps,
            dt_s=0.01,
            decimation=decimation,
        ),
    )


def _reference_lstm(w: PredictorWeights, x: np.ndarray) -> np.ndarray:
    """Scalar-loop LSTM written from the torch.nn.LSTM documentation equations."""
    H = w.hidden_size
    out = np.zeros(x.shape[:2])
    for b in range(x.shape[0]):
        h, c = np.zeros(H), np.zeros(H)
        for t in range(x.shape[1]):
            z = w.weight_ih @ x[b, t] + w.bias_ih + w.weight_hh @ h + w.bias_hh
            i, f = 1 / (1 + np.exp(-z[:H])), 1 / (1 + np.exp(-z[H : 2 * H]))
            g, o = np.tanh(z[2 * H : 3 * H]), 1 / (1 + np.exp(-z[3 * H :]))
            c = f * c + i * g
            h = o * np.tanh(c)
            out[b, t] = w.fc_weight[0] @ h + w.fc_bias[0]
    return out


def test_inference_matches_reference_equations() -> None:
    """The vectorised LSTM equals a per-element loop of torch's documented equations."""
    w = _random_weights()
    x = np.random.default_rng(1).uniform(0, 1, size=(3, 20, 1))
    np.testing.assert_allclose(lstm_forward(w, x), _reference_lstm(w, x), atol=1e-12)


def test_inference_out_of_range_mass_refused() -> None:
    """Masses outside the trained range raise OutOfRangeError instead of extrapolating."""
    p = Predictor(_random_weights())
    for m in (0.0, 0.019, 0.2, -0.1):
        with pytest.raises(OutOfRangeError, match="outside the predictor's trained range"):
            p.predict(m)
    assert p.predict(0.19).shape == (20,)
    assert p.predict(0.02).shape == (20,)


def test_inference_decimated_output_is_interpolated() -> None:
    """With decimation 10 the LSTM runs at 10 Hz and d_p is interpolated back to 100 Hz."""
    w = _random_weights(n_steps=95, decimation=10)
    p = Predictor(w)
    d = p.predict(0.1)
    assert d.shape == (95,)
    y = lstm_forward(w, p.encode(np.array([0.1])))[0] * w.meta.output_scale
    assert y.shape == (10,)
    np.testing.assert_allclose(d[::10], y, atol=1e-15)


def test_inference_weights_roundtrip_and_hash(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Saved weights load back identically and keep their hash."""
    w = _random_weights()
    path = tmp_path / "w.npz"
    save_weights(w, path)
    w2 = load_weights(path)
    assert weights_hash(w2) == weights_hash(w)
    for k, v in w.arrays().items():
        np.testing.assert_array_equal(v, w2.arrays()[k])


def test_inference_shipped_weights_load() -> None:
    """The package ships default weights covering the paper's masses 0.095 and 0.145 kg."""
    p = Predictor.load()
    assert DEFAULT_WEIGHTS_PATH.exists()
    lo, hi = p.mass_range_kg
    assert lo <= 0.095 <= hi
    assert lo <= 0.145 <= hi
    assert p.predict(0.095).shape == (p.meta.n_steps,)
    assert p.meta.n_steps == 770
    assert p.meta.dt_s == 0.01


def test_inference_import_path_has_no_torch() -> None:
    """Loading the predictor and computing a prediction never imports torch."""
    code = (
        "import sys, json\n"
        "from companion.predictor.inference import Predictor\n"
        "p = Predictor.load(); p.predict(0.1)\n"
        "print(json.dumps([m for m in ('torch', 'scipy', 'cvxpy') if m in sys.modules]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert "torch" not in loaded
