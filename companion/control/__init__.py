"""Control core: LTI blocks, disturbance observers, baseline controller, design analysis."""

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
