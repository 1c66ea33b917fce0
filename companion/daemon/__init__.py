"""The companion daemon: the service that composes the mocap input, the vehicle link, the
control loop, the failsafe state machine and the mission API.

Re-exports are lazy so that importing one submodule does not load MAVSDK, zenoh or the rest of
the daemon.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["CompanionService", "MocapInput", "VehicleLink"]

_WHERE = {
    "MocapInput": "companion.daemon.mocap_input",
    "VehicleLink": "companion.daemon.vehicle_link",
    "CompanionService": "companion.daemon.service",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'companion.daemon' has no attribute {name!r}")
