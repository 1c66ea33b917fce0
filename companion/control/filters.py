"""Small streaming filters shared by the control law and the daemon's hover detection."""

from __future__ import annotations

import math

__all__ = ["LowPassDerivative"]


class LowPassDerivative:
    """First-order low-pass differentiator: the backward difference of the input, filtered by
    ``1/(τs + 1)`` with ``τ = 1/(2π·fc_hz)`` (discretised per sample with ``α = dt/(τ + dt)``,
    so an irregular sample time is handled).

    >>> d = LowPassDerivative(fc_hz=1e6)   # a cut-off far above the sample rate: no lag
    >>> d.update(0.0, 0.01), round(d.update(0.02, 0.01), 6)
    (0.0, 2.0)
    """

    def __init__(self, fc_hz: float) -> None:
        if not fc_hz > 0.0:
            raise ValueError(f"fc_hz must be > 0, got {fc_hz!r}")
        self._tau = 1.0 / (2.0 * math.pi * fc_hz)
        self._last: float | None = None
        self.value = 0.0

    def reset(self, x: float | None = None, value: float = 0.0) -> None:
        """Forget the history: ``x`` is the previous input (``None``: none yet)."""
        self._last, self.value = x, value

    def update(self, x: float, dt_s: float) -> float:
        """Feed the input ``x`` taken ``dt_s`` seconds after the previous one; the filtered
        derivative (units of x per second)."""
        if self._last is not None and dt_s > 0.0:
            raw = (x - self._last) / dt_s
            alpha = dt_s / (self._tau + dt_s)
            self.value += alpha * (raw - self.value)
        self._last = x
        return self.value
