"""Control core: LTI blocks, disturbance observers, baseline controller, design analysis.

Re-exports are lazy (PEP 562 module ``__getattr__``): ``import companion.control.dob`` or the
daemon's flying path (``baseline``, ``dob``, ``lti`` streaming) must not load scipy, which
``analysis`` and ``augment`` need; those load on first attribute access.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .analysis import (
        DesignChecks,
        PerturbedCheck,
        characteristic_polynomial,
        check_design,
        cutoff_hz,
        small_gain_H,
    )
    from .augment import (
        AugmentedPlant,
        build_F,
        build_T,
        learning_path,
        simulate_actual_system,
        simulate_simulated_system,
    )
    from .baseline import GRAVITY_M_S2, AltitudeController, AltitudeGains
    from .dob import DobLimits, DobSample, HybridDOB, InverseDesign, StandardDOB, stable_inverse
    from .lti import DiscreteLTI, DiscreteSS, DiscreteTF, as_ss, as_tf, check_ss_shapes

__all__ = [
    "GRAVITY_M_S2",
    "AltitudeController",
    "AltitudeGains",
    "AugmentedPlant",
    "DesignChecks",
    "DiscreteLTI",
    "DiscreteSS",
    "DiscreteTF",
    "DobLimits",
    "DobSample",
    "HybridDOB",
    "InverseDesign",
    "PerturbedCheck",
    "StandardDOB",
    "as_ss",
    "as_tf",
    "build_F",
    "build_T",
    "characteristic_polynomial",
    "check_design",
    "check_ss_shapes",
    "cutoff_hz",
    "learning_path",
    "simulate_actual_system",
    "simulate_simulated_system",
    "small_gain_H",
    "stable_inverse",
]

_WHERE = {
    **dict.fromkeys(
        (
            "DesignChecks",
            "PerturbedCheck",
            "characteristic_polynomial",
            "check_design",
            "cutoff_hz",
            "small_gain_H",
        ),
        "analysis",
    ),
    **dict.fromkeys(
        (
            "AugmentedPlant",
            "build_F",
            "build_T",
            "learning_path",
            "simulate_actual_system",
            "simulate_simulated_system",
        ),
        "augment",
    ),
    **dict.fromkeys(("GRAVITY_M_S2", "AltitudeController", "AltitudeGains"), "baseline"),
    **dict.fromkeys(
        ("DobLimits", "DobSample", "HybridDOB", "InverseDesign", "StandardDOB", "stable_inverse"),
        "dob",
    ),
    **dict.fromkeys(
        ("DiscreteLTI", "DiscreteSS", "DiscreteTF", "as_ss", "as_tf", "check_ss_shapes"), "lti"
    ),
}


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{where}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
