"""Built-in SITL: a Tarot-650-class quadrotor plant with PX4 / ArduPilot autopilot emulation.

In-process API (no sockets): :class:`SimVehicle` stepped with ``step(dt_s)``; configuration in
:class:`PlantConfig` (``sitl/default_plant.toml``). The real-time MAVLink/zenoh process is
``python -m sitl``.
"""

from sitl.config import DEFAULT_PLANT_TOML, GRAVITY_M_S2, PlantConfig, load_plant_config
from sitl.params import ParamEntry, ParamStore
from sitl.plant import QuadPlant, thrust_fraction, thrust_norm_for_fraction
from sitl.vehicle import SimVehicle, VehicleState

__all__ = [
    "DEFAULT_PLANT_TOML",
    "GRAVITY_M_S2",
    "ParamEntry",
    "ParamStore",
    "PlantConfig",
    "QuadPlant",
    "SimVehicle",
    "VehicleState",
    "load_plant_config",
    "thrust_fraction",
    "thrust_norm_for_fraction",
]
