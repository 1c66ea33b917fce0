"""Artefact reuse for the experiment: one directory per step, keyed by a hash of its inputs.

Each step ``name`` lives in ``<out>/artefacts/<name>/``. Its *inputs* (a JSON-able mapping:
configuration values, the keys of the steps it depends on, file hashes) are hashed with
:func:`inputs_key` (SHA-256 of canonical JSON, floats by ``repr`` so the key is exact). The
step writes its files into the directory and then :meth:`StepDir.commit` writes
``manifest.json`` (key, inputs, file list with SHA-256, wall time) atomically, last. A later
run reuses the step only when ``manifest.json`` exists, its key equals the new key and every
listed file is still there with the same checksum; otherwise the directory is emptied and the
step is recomputed. A crash mid-step leaves no manifest, so the step is redone.

Because a step's key includes the keys of the steps it reads, a change anywhere upstream
(e.g. a different plant file changes identification, hence the design, the dataset labels,
the predictor and every learning signal) invalidates exactly the steps downstream of it.

>>> import tempfile, pathlib
>>> store = ArtefactStore(pathlib.Path(tempfile.mkdtemp()))
>>> step = store.step("demo", {"mass_kg": 0.095})
>>> step.reusable
False
>>> _ = (step.path / "x.txt").write_text("1")
>>> step.commit({"result": 1})
>>> store.step("demo", {"mass_kg": 0.095}).reusable
True
>>> store.step("demo", {"mass_kg": 0.145}).reusable
False
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
import time
from collections.abc import Mapping
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.atomic import TMP_PREFIX, atomic_write_bytes

__all__ = ["ArtefactStore", "StepDir", "canonical", "file_sha256", "inputs_key"]

_LOG = logging.getLogger(__name__)
_MANIFEST = "manifest.json"


def canonical(value: Any) -> Any:
    """A JSON-able canonical form: floats as ``repr``, mappings sorted, arrays as lists."""
    if hasattr(value, "model_dump"):
        return canonical(value.model_dump(mode="json"))
    if is_dataclass(value) and not isinstance(value, type):
        return canonical(asdict(value))
    if isinstance(value, np.ndarray):
        return [canonical(v) for v in value.tolist()]
    if isinstance(value, bool | None | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return repr(f) if math.isfinite(f) else str(f)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    raise TypeError(f"cannot hash a {type(value).__name__} into an artefact key")


def inputs_key(inputs: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of ``inputs``."""
    blob = json.dumps(canonical(inputs), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class StepDir:
    """One step's directory: ``path``, ``key`` and whether the stored result is reusable."""

    def __init__(self, path: Path, name: str, inputs: Mapping[str, Any]) -> None:
        self.path = path
        self.name = name
        self.inputs = dict(inputs)
        self.key = inputs_key(inputs)
        self._t0 = time.monotonic()
        self.manifest: dict[str, Any] | None = self._check()
        if self.manifest is None:
            if path.exists():
                shutil.rmtree(path)
            path.mkdir(parents=True, exist_ok=True)

    @property
    def reusable(self) -> bool:
        """A complete result made from the same inputs is on disk."""
        return self.manifest is not None

    @property
    def result(self) -> dict[str, Any]:
        """The ``result`` dict stored by :meth:`commit` (empty if not reusable)."""
        return dict((self.manifest or {}).get("result", {}))

    def _check(self) -> dict[str, Any] | None:
        man_path = self.path / _MANIFEST
        if not man_path.exists():
            return None
        try:
            man: dict[str, Any] = json.loads(man_path.read_text(encoding="utf-8"))
            if man.get("key") != self.key:
                _LOG.info("step %s: inputs changed, recomputing", self.name)
                return None
            for rel, digest in man.get("files", {}).items():
                if file_sha256(self.path / rel) != digest:
                    _LOG.warning("step %s: %s changed on disk, recomputing", self.name, rel)
                    return None
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            _LOG.warning("step %s: unreadable manifest (%s), recomputing", self.name, exc)
            return None
        return man

    def commit(self, result: Mapping[str, Any] | None = None) -> None:
        """Record the step as complete: checksum every file under the directory, then write
        the manifest atomically."""
        files = {
            str(p.relative_to(self.path)): file_sha256(p)
            for p in sorted(self.path.rglob("*"))
            if p.is_file() and p.name != _MANIFEST and not p.name.startswith(TMP_PREFIX)
        }
        man = {
            "step": self.name,
            "key": self.key,
            "inputs": canonical(self.inputs),
            "files": files,
            "result": dict(result or {}),
            "wall_time_s": time.monotonic() - self._t0,
            "created_unix_s": time.time(),
        }
        text = json.dumps(man, indent=1) + "\n"
        atomic_write_bytes(self.path / _MANIFEST, text.encode("utf-8"))
        self.manifest = man


class ArtefactStore:
    """Step directories under ``<root>/artefacts``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root) / "artefacts"
        self.root.mkdir(parents=True, exist_ok=True)

    def step(self, name: str, inputs: Mapping[str, Any]) -> StepDir:
        """The directory of step ``name`` for these inputs (emptied unless reusable)."""
        return StepDir(self.root / name, name, inputs)
