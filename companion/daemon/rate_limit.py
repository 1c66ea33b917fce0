"""A token bucket per key: the mission API's rate limit per command key.

>>> t = [0.0]
>>> limit = KeyedRateLimit(rate_hz=2.0, burst=2, clock=lambda: t[0])
>>> [limit.allow("a") for _ in range(3)], limit.allow("b")
([True, True, False], True)
>>> t[0] = 0.5
>>> limit.allow("a"), limit.allow("a")
(True, False)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["KeyedRateLimit"]


class KeyedRateLimit:
    """``allow(key)``: whether a request on ``key`` fits its bucket (``burst`` requests, refilled
    at ``rate_hz``). Thread-safe and constant-time; the keys are fixed by the caller (the
    served commands), so the table does not grow with what senders choose."""

    def __init__(
        self, *, rate_hz: float, burst: int, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not rate_hz > 0.0 or burst < 1:
            raise ValueError("rate_hz must be > 0 and burst ≥ 1")
        self._rate_hz = float(rate_hz)
        self._burst = float(burst)
        self._clock = clock
        self._lock = threading.Lock()
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, last time s)

    def allow(self, key: str) -> bool:
        now_s = self._clock()
        with self._lock:
            tokens, last_s = self._buckets.get(key, (self._burst, now_s))
            tokens = min(self._burst, tokens + (now_s - last_s) * self._rate_hz)
            if tokens < 1.0:
                self._buckets[key] = (tokens, now_s)
                return False
            self._buckets[key] = (tokens - 1.0, now_s)
            return True
