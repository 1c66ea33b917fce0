"""Built-in SITL: a Tarot-650-class quadrotor plant with PX4 / ArduPilot autopilot emulation.

In-process API (no sockets): :class:`SimVehicle` stepped with ``step(dt_s)``; configuration in
:class:`PlantConfig` (``sitl/default_plant.toml``). The real-time MAVLink/zenoh process is
``python -m sitl``, started on free loopback ports by :func:`running_sitl`
(:mod:`sitl.process`).

Presets in ``sitl/presets`` (``--plant px4-sih-quadx``) turn on opt-in models: a rigid body with
PX4-structured attitude/rate loops and mixer (:mod:`sitl.attitude_control`), an EKF2-like height
estimator (:mod:`sitl.estimator`) and PX4 v1.16's hover-thrust hand-over.
"""

from sitl.config import (
    DEFAULT_PLANT_TOML,
    GRAVITY_M_S2,
    PlantConfig,
    load_plant_config,
    preset_names,
    resolve_plant_path,
)
from sitl.params import ParamEntry, ParamStore
from sitl.plant import QuadPlant, thrust_fraction, thrust_norm_for_fraction
from sitl.process import SitlHandle, SitlStartError, running_sitl
from sitl.vehicle import SimVehicle, VehicleState

__all__ = [
    "DEFAULT_PLANT_TOML",
    "GRAVITY_M_S2",
    "ParamEntry",
    "ParamStore",
    "PlantConfig",
    "QuadPlant",
    "SimVehicle",
    "SitlHandle",
    "SitlStartError",
    "VehicleState",
    "load_plant_config",
    "preset_names",
    "resolve_plant_path",
    "running_sitl",
    "thrust_fraction",
    "thrust_norm_for_fraction",
]
