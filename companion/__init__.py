"""companion: hybrid disturbance-observer companion daemon for delivery drones."""

from companion.errors import CompanionError

__all__ = ["CompanionError", "__version__"]
__version__ = "0.1.0"
