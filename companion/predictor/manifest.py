"""The manifest of a ``companion learn`` output: what belongs together.

``DIR/manifest.json`` binds the predictor file, the cached learning signals and the DOB design
they were made for::

    {"format": 1, "kind": "companion-learn", "created_utc": "...",
     "mode": "thrust", "sample_time_s": 0.01, "n_steps": 770, "window_s": 7.7,
     "design": {"file": "design.json", "sha256": "<file bytes>", "hash": "<dob_design_hash>",
                "hover_thrust": 0.5},
     "predictor": {"kind": "release-model" | "lstm", "file": "predictor.npz",
                   "weights_sha256": "<weights hash>", "mass_range_kg": [lo, hi]},
     "signals": {"dir": "signals", "namespace": "thrust-lifted", "method": "lifted",
                 "key": "<cache key>", "resolution_kg": 0.001, "masses_kg": [...]},
     "drops": [{"log": "...", "sha256": "...", "mass_kg": 0.06, "dob": "standard", ...}],
     "labels": "labels.npz", "report": "learn_report.json"}

``design.hash`` is :func:`dob_design_hash` (mode, sample time and the P̂, Q, M coefficients:
what the daemon's control law runs), ``predictor.weights_sha256`` the predictor's own hash
(:func:`~companion.predictor.weights_io.weights_hash` or
:func:`~companion.predictor.release_model.release_model_hash`) and ``signals.key`` the
learning-signal cache key (:class:`~companion.predictor.signals.LearningSignalProvider`), which
covers P̂, C, M, Q, the method, the sample time, the length and the predictor hash.
:func:`binding_mismatch` names the first thing that does not belong together.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from companion.control.design import DobDesign
from companion.predictor.cache import design_hash

__all__ = ["MANIFEST_FORMAT", "binding_mismatch", "dob_design_hash", "load_manifest"]

MANIFEST_FORMAT = 1


def dob_design_hash(design: DobDesign) -> str:
    """SHA-256 of what a DOB design runs: mode, sample time, P̂, Q and M coefficients."""
    return design_hash(
        {
            "mode": str(design.mode),
            "dt_s": float(design.dt_s),
            "P_hat": design.p_hat.to_json(),
            "Q": design.q.to_json(),
            "M": design.m.to_json(),
        }
    )


def load_manifest(path: Path) -> dict[str, Any]:
    """Read and check the shape of a ``companion learn`` manifest (ValueError names the fault)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read learn manifest {path}: {exc}") from exc
    if not isinstance(data, dict) or data.get("kind") != "companion-learn":
        raise ValueError(f"{path} is not a companion learn manifest")
    if data.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{path}: manifest format {data.get('format')!r}, expected 1")
    for section, keys in (
        ("design", ("hash",)),
        ("predictor", ("file", "weights_sha256")),
        ("signals", ("dir", "key", "method")),
    ):
        part = data.get(section)
        if not isinstance(part, dict) or any(k not in part for k in keys):
            raise ValueError(f"{path}: manifest section {section!r} lacks {keys}")
    if data.get("mode") not in ("thrust", "position"):
        raise ValueError(f"{path}: manifest mode {data.get('mode')!r}")
    return data


def binding_mismatch(
    manifest: dict[str, Any] | None,
    *,
    design: DobDesign,
    predictor_mode: str,
    predictor_hash: str,
    signal_key: str | None = None,
    method: str | None = None,
) -> str | None:
    """Why the predictor, the signals and the running design do not belong together, or
    ``None``. Without a manifest only the predictor's own mode is checked."""
    mode = str(design.mode)
    if predictor_mode != mode:
        return (
            f"mode mismatch: the predictor's labels were made in {predictor_mode} mode, "
            f"the daemon flies {mode} mode"
        )
    if manifest is None:
        return None
    if manifest["mode"] != mode:
        return (
            f"mode mismatch: the learn manifest is for {manifest['mode']} mode, the daemon "
            f"flies {mode} mode"
        )
    want = manifest["design"]["hash"]
    have = dob_design_hash(design)
    if want != have:
        return (
            f"design mismatch: the signals were learned for design {want[:12]}…, the daemon "
            f"runs design {have[:12]}… ({design.source})"
        )
    bound = str(manifest["predictor"]["weights_sha256"])
    if bound != predictor_hash:
        return (
            f"weights mismatch: the manifest binds predictor {bound[:12]}…, the loaded one is "
            f"{predictor_hash[:12]}…"
        )
    sig = manifest["signals"]
    if method == sig["method"] and signal_key is not None and signal_key != sig["key"]:
        hover = manifest["design"].get("hover_thrust")
        return (
            f"signals mismatch: the cached signals were made for key {sig['key'][:12]}… "
            f"(hover thrust {hover}), the daemon's loop gives {signal_key[:12]}…"
        )
    return None
