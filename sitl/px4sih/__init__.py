"""PX4 SITL with its SIH simulator as the vehicle of the project's tests and experiment.

Opt-in: it needs a PX4 v1.16 SITL build named by ``PX4_SITL_DIR`` (``build/px4_sitl_default``;
see docs/px4-sih.md). ``python -m sitl.px4sih`` runs the rig (:mod:`sitl.px4sih.rig`): PX4
headless, mocap poses from SIH's ground truth on zenoh, the payload emulated by ``SIH_MASS``
(lowered at the release command the rig sees on the API link), the built-in SITL's faults.
:func:`running_px4_sih` starts it on free loopback ports like :func:`sitl.running_sitl`.
"""

from sitl.px4sih.launcher import PX4_SITL_DIR_ENV, Px4Process, Px4StartError, px4_sitl_dir
from sitl.px4sih.process import query_state, running_px4_sih, wait_px4_ready
from sitl.px4sih.rig import Px4SihRig, RigConfig, estimator_params

__all__ = [
    "PX4_SITL_DIR_ENV",
    "Px4Process",
    "Px4SihRig",
    "Px4StartError",
    "RigConfig",
    "estimator_params",
    "px4_sitl_dir",
    "query_state",
    "running_px4_sih",
    "wait_px4_ready",
]
