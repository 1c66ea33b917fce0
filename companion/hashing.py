"""Content hashes: SHA-256 of a canonical JSON form of nested mappings, lists and numbers.

Floats are hashed by ``repr`` (exact: equal hashes mean bit-equal coefficients), mapping keys
sorted, numpy arrays by shape and values. Used for the learning-signal cache keys and the DOB
design files' ``content_hash``.

>>> content_hash({"dt_s": 0.01, "Q": {"num": [0.0, 0.4425]}}) == content_hash(
...     {"Q": {"num": [0.0, 0.4425]}, "dt_s": 0.01})
True
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["content_hash"]


def _canonical(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {"shape": list(value.shape), "data": [repr(float(v)) for v in value.ravel()]}
    if isinstance(value, float | np.floating):
        return repr(float(value))
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, int | str | bool) or value is None:
        return value
    raise TypeError(f"content_hash: cannot hash a {type(value).__name__}")


def content_hash(parts: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON form of ``parts`` (module docstring)."""
    blob = json.dumps(_canonical(parts), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()
