"""Hover detection: "hovering steadily" before a drop is accepted."""

from __future__ import annotations

from collections.abc import Callable

from companion.config import HoverConfig
from companion.control.filters import LowPassDerivative

__all__ = ["HoverDetector"]

#: Cut-off of the vertical-speed estimate, Hz (a 90 ms time constant at 100 Hz mocap).
VZ_CUTOFF_HZ = 1.77


class HoverDetector:
    """Steady when the daemon is in control (``in_control()``), the altitude is within
    ``tolerance_m`` of the reference and the filtered vertical speed within ``max_speed_m_s``,
    continuously for ``steady_s``. The speed uses the poses' capture times, so arrival jitter
    does not corrupt it."""

    def __init__(self, config: HoverConfig, *, in_control: Callable[[], bool]) -> None:
        self.config = config
        self._in_control = in_control
        self._vz = LowPassDerivative(VZ_CUTOFF_HZ)
        self._t_prev_s: float | None = None
        self._steady_since_s: float | None = None
        self._steady = False

    @property
    def hovering(self) -> bool:
        """Hovering steadily now (never while the daemon is not in control)."""
        return self._steady and self._in_control()

    @property
    def vz_m_s(self) -> float:
        """Filtered vertical speed, m/s (up)."""
        return self._vz.value

    def update(self, *, z_m: float, t_capture_s: float, z_ref_m: float) -> bool:
        """Feed one pose (mocap z up, m; capture time, s; the altitude reference, m)."""
        if self._t_prev_s is None or t_capture_s > self._t_prev_s:
            dt = 0.0 if self._t_prev_s is None else t_capture_s - self._t_prev_s
            self._vz.update(z_m, dt)
            self._t_prev_s = t_capture_s
        h = self.config
        ok = (
            self._in_control()
            and abs(z_m - z_ref_m) <= h.tolerance_m
            and abs(self._vz.value) <= h.max_speed_m_s
        )
        if not ok:
            self._steady_since_s = None
        elif self._steady_since_s is None:
            self._steady_since_s = t_capture_s
        self._steady = (
            self._steady_since_s is not None and t_capture_s - self._steady_since_s >= h.steady_s
        )
        return self.hovering
