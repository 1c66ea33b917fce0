"""Exception hierarchy: one root, subclasses that carry context."""

from __future__ import annotations

__all__ = [
    "CacheError",
    "CompanionError",
    "ConfigError",
    "DesignError",
    "DropRefusedError",
    "OutOfRangeError",
    "VehicleLinkError",
]


class CompanionError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(CompanionError):
    """A configuration file or value is invalid."""


class DesignError(CompanionError):
    """A control design step failed (unstable result, infeasible LMI, ...)."""


class OutOfRangeError(CompanionError):
    """A request lies outside the range a model was built for (no extrapolation)."""


class CacheError(CompanionError):
    """A cache entry is missing, stale or corrupt."""


class VehicleLinkError(CompanionError):
    """The MAVLink link to the autopilot failed or a command was rejected."""


class DropRefusedError(CompanionError):
    """A drop request was refused before anything moved.

    ``code`` is the machine-readable refusal code of the mission API.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
