"""On-disk cache of per-mass learning signals.

One entry per namespace (e.g. ``thrust-lifted``: mode and learning-filter method, so signal
families coexist) and quantised mass (default resolution 1 g):
``thrust-lifted_m000095x1000ug.npz`` holding the arrays of a :class:`LearningSignal` plus the
design hash, and a sidecar ``.json`` with the SHA-256 of the ``.npz`` bytes and the design
hash. The design hash (:func:`design_hash`) covers everything that determines a signal: P̂,
C, M, Q coefficients, the learning-filter method and its parameters, the predictor weights
hash and the sample time.

Lookup outcomes (:class:`CacheStatus`): ``hit``; ``miss`` (no entry); ``stale`` (the entry was
made for another design hash); ``corrupt`` (sidecar missing or unreadable, checksum mismatch,
truncated or unreadable ``.npz``, missing arrays, hash inside the ``.npz`` disagreeing with the
sidecar). Stale and corrupt entries are logged, deleted and never returned; the caller rebuilds.

Writes are atomic (:func:`companion.atomic.atomic_write_bytes`: temp file in the same directory,
``fsync``, ``os.replace``, ``fsync`` of the directory), the ``.npz`` first, then the sidecar
(written last, so a crash in between leaves a checksum mismatch, i.e. ``corrupt``).

Location (:func:`default_cache_dir`): ``$STATE_DIRECTORY`` (systemd ``StateDirectory=``, first
entry) if set, else ``$XDG_CACHE_HOME/companion``, else ``~/.cache/companion``; a
``learning_signals`` sub-directory of that. Any directory can be passed instead.
"""

from __future__ import annotations

import enum
import hashlib
import io
import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.atomic import atomic_write_bytes
from companion.hashing import content_hash

__all__ = [
    "CacheStatus",
    "LearningSignal",
    "SignalCache",
    "default_cache_dir",
    "design_hash",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]
_ARRAYS = ("d_l", "e_p", "e_a_pred", "d_p")


@dataclass(frozen=True, slots=True)
class LearningSignal:
    """The per-mass signals of Algorithm 1, k = 0 at the drop command, sample time ``dt_s``.

    d_l: learning signal (DOB-channel units). e_p: simulated tracking error, m.
    e_a_pred: predicted actual tracking error ``T{e_p}``, m. d_p: predicted disturbance.
    key: the design hash the signal was made for. mass_kg: the quantised mass, kg.
    """

    mass_kg: float
    d_l: FloatArray
    e_p: FloatArray
    e_a_pred: FloatArray
    d_p: FloatArray
    key: str
    dt_s: float = 0.01


class CacheStatus(enum.Enum):
    """Outcome of a cache lookup."""

    HIT = "hit"
    MISS = "miss"
    STALE = "stale"
    CORRUPT = "corrupt"


def default_cache_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$STATE_DIRECTORY`` → ``$XDG_CACHE_HOME/companion`` → ``~/.cache/companion``."""
    env = os.environ if env is None else env
    state = env.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state) / "learning_signals"
    xdg = env.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg else Path(env.get("HOME", str(Path.home()))) / ".cache"
    return base / "companion" / "learning_signals"


def design_hash(parts: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a canonical JSON form of ``parts`` (floats by ``repr``, exact):
    :func:`companion.hashing.content_hash`.

    >>> design_hash({"dt_s": 0.01, "Q": {"num": [0.0, 0.4425]}}) == design_hash(
    ...     {"Q": {"num": [0.0, 0.4425]}, "dt_s": 0.01})
    True
    """
    return content_hash(parts)


class SignalCache:
    """Per-mass learning-signal store.

    directory: where entries live (default :func:`default_cache_dir`); created on first write.
    mass_resolution_kg: float in (0, inf), kg — masses are rounded to this grid (default 1 g).
    """

    def __init__(self, directory: Path | None = None, *, mass_resolution_kg: float = 0.001):
        if mass_resolution_kg <= 0:
            raise ValueError("mass_resolution_kg must be positive")
        self.directory = Path(directory) if directory is not None else default_cache_dir()
        self.mass_resolution_kg = mass_resolution_kg

    def quantise(self, mass_kg: float) -> float:
        """The cache's grid mass for ``mass_kg``, kg."""
        return round(mass_kg / self.mass_resolution_kg) * self.mass_resolution_kg

    def _stem(self, mass_kg: float, namespace: str) -> str:
        steps = round(mass_kg / self.mass_resolution_kg)
        res_ug = round(self.mass_resolution_kg * 1e6)
        prefix = f"{namespace}_" if namespace else ""
        return f"{prefix}m{steps:06d}x{res_ug}ug"

    def paths(self, mass_kg: float, namespace: str = "") -> tuple[Path, Path]:
        """(entry .npz, sidecar .json) for ``mass_kg``. ``namespace`` (e.g. ``thrust-lifted``)
        separates signal families that coexist; within one, a new design hash is stale."""
        if namespace and not all(ch.isalnum() or ch in "-_." for ch in namespace):
            raise ValueError(f"cache namespace {namespace!r} must be [A-Za-z0-9._-]")
        stem = self._stem(mass_kg, namespace)
        return self.directory / f"{stem}.npz", self.directory / f"{stem}.json"

    def _discard(self, mass_kg: float, namespace: str) -> None:
        for p in self.paths(mass_kg, namespace):
            p.unlink(missing_ok=True)

    def lookup(
        self, mass_kg: float, key: str, *, namespace: str = ""
    ) -> tuple[CacheStatus, LearningSignal | None]:
        """Find the entry for ``mass_kg`` made for design hash ``key``."""
        npz_path, side_path = self.paths(mass_kg, namespace)
        if not npz_path.exists() and not side_path.exists():
            return CacheStatus.MISS, None
        try:
            side = json.loads(side_path.read_text())
            blob = npz_path.read_bytes()
            if hashlib.sha256(blob).hexdigest() != side["sha256"]:
                raise ValueError("checksum mismatch")
            if side["key"] != key:
                _LOG.warning(
                    "stale learning-signal entry %s (design %s…, wanted %s…); rebuilding",
                    npz_path,
                    str(side["key"])[:12],
                    key[:12],
                )
                self._discard(mass_kg, namespace)
                return CacheStatus.STALE, None
            with np.load(io.BytesIO(blob), allow_pickle=False) as data:
                if str(data["key"]) != key:
                    raise ValueError("design hash inside the entry disagrees with the sidecar")
                arrays = {k: np.asarray(data[k], dtype=np.float64) for k in _ARRAYS}
                signal = LearningSignal(
                    mass_kg=float(data["mass_kg"]),
                    key=key,
                    dt_s=float(data["dt_s"]),
                    **arrays,
                )
        except (OSError, ValueError, KeyError, TypeError, EOFError) as exc:
            _LOG.warning("corrupt learning-signal entry %s (%s); rebuilding", npz_path, exc)
            self._discard(mass_kg, namespace)
            return CacheStatus.CORRUPT, None
        return CacheStatus.HIT, signal

    def get(self, mass_kg: float, key: str, *, namespace: str = "") -> LearningSignal | None:
        """The cached signal, or ``None`` on miss/stale/corrupt."""
        return self.lookup(mass_kg, key, namespace=namespace)[1]

    def put(self, signal: LearningSignal, *, namespace: str = "") -> Path:
        """Store ``signal`` atomically under its mass; return the entry path."""
        self.directory.mkdir(parents=True, exist_ok=True)
        npz_path, side_path = self.paths(signal.mass_kg, namespace)
        buf = io.BytesIO()
        payload: dict[str, Any] = {
            "key": np.array(signal.key),
            "mass_kg": np.array(signal.mass_kg),
            "dt_s": np.array(signal.dt_s),
            **{k: np.asarray(getattr(signal, k), dtype=np.float64) for k in _ARRAYS},
        }
        np.savez(buf, **payload)
        blob = buf.getvalue()
        atomic_write_bytes(npz_path, blob)
        side = {
            "sha256": hashlib.sha256(blob).hexdigest(),
            "key": signal.key,
            "mass_kg": signal.mass_kg,
            "format": 1,
        }
        atomic_write_bytes(side_path, (json.dumps(side, sort_keys=True) + "\n").encode())
        return npz_path
