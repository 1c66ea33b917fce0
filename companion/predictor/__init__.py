"""Disturbance predictor (Fig. 11 LSTM), drop labels, dataset and per-mass learning signals.

Light names (torch-free, numpy only) are imported eagerly; the rest load on first use so that
``from companion.predictor import Predictor`` stays cheap on the vehicle (no scipy, no torch).
Torch is imported only by ``torch_model`` and ``train`` (not re-exported here).
"""

from __future__ import annotations

import importlib
from typing import Any

from companion.predictor.cache import (
    CacheStatus,
    LearningSignal,
    SignalCache,
    default_cache_dir,
    design_hash,
)
from companion.predictor.inference import Predictor, lstm_forward
from companion.predictor.weights_io import (
    DEFAULT_WEIGHTS_PATH,
    PredictorMeta,
    PredictorWeights,
    load_weights,
    save_weights,
    weights_hash,
)

_LAZY = {
    "DropTrace": "companion.predictor.labels",
    "Label": "companion.predictor.labels",
    "LabelConfig": "companion.predictor.labels",
    "compute_label": "companion.predictor.labels",
    "trace_from_log": "companion.predictor.labels",
    "LearningSignalProvider": "companion.predictor.signals",
    "SignalDesign": "companion.predictor.signals",
    "compute_learning_signal": "companion.predictor.signals",
    "DatasetConfig": "companion.predictor.dataset",
    "build_dataset": "companion.predictor.dataset",
    "load_dataset": "companion.predictor.dataset",
}

__all__ = [
    "DEFAULT_WEIGHTS_PATH",
    "CacheStatus",
    "DatasetConfig",
    "DropTrace",
    "Label",
    "LabelConfig",
    "LearningSignal",
    "LearningSignalProvider",
    "Predictor",
    "PredictorMeta",
    "PredictorWeights",
    "SignalCache",
    "SignalDesign",
    "build_dataset",
    "compute_label",
    "compute_learning_signal",
    "default_cache_dir",
    "design_hash",
    "load_dataset",
    "load_weights",
    "lstm_forward",
    "save_weights",
    "trace_from_log",
    "weights_hash",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'companion.predictor' has no attribute {name!r}")
