"""The companion daemon (issue 5): config, control law, mocap input, vehicle link, service.

Re-exports are lazy so that importing one submodule (``companion.daemon.auth``,
``companion.control.law`` from the simulation) does not load MAVSDK, zenoh or the rest of
the daemon.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "CompanionConfig",
    "CompanionService",
    "ControlLaw",
    "ControlOutput",
    "DobDesign",
    "MocapInput",
    "Setpoint",
    "VehicleLink",
    "design_for_mode",
    "load_config",
]

_WHERE = {
    "CompanionConfig": "companion.config",
    "load_config": "companion.config",
    "ControlLaw": "companion.control.law",
    "ControlOutput": "companion.control.law",
    "Setpoint": "companion.control.law",
    "DobDesign": "companion.control.design",
    "design_for_mode": "companion.control.design",
    "MocapInput": "companion.daemon.mocap_input",
    "VehicleLink": "companion.daemon.vehicle_link",
    "CompanionService": "companion.daemon.service",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'companion.daemon' has no attribute {name!r}")
