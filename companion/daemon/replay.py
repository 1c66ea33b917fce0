"""Freshness of signed requests without a trustworthy wall clock: the reference clock and the
persisted nonce cache.

A Raspberry Pi has no real-time clock: at boot its wall clock is whatever was saved at the
last shutdown (or 1970) until NTP steps it, and an NTP step can go back. The mission API
judges a request's ``auth.ts`` against an :class:`AnchoredClock` instead: Unix time read once,
then advanced by ``time.monotonic``, so a wall-clock step back never moves it back (it
follows a step forward: the Pi's clock being set after boot). It also never starts behind a
floor, the newest time the :class:`ReplayCache` file records, so a daemon restarted with its
clock restored to the past does not reopen the window of requests it has already judged.

:class:`ReplayCache` keeps every accepted nonce with its request's ``ts`` while that ``ts``
could still pass the skew check (``ts ≥ reference − max_skew_s``), and writes the set to
``<state directory>/replay-<vehicle>.json`` (atomically, fsync'd) before the request is acted
on, so a fast restart does not accept a replay. Since the reference never goes back across
restarts either, a forgotten nonce is one whose request the skew check refuses anyway.

>>> clock = AnchoredClock(floor_s=0.0, wall=lambda: 1000.0, monotonic=lambda: 5.0)
>>> clock.now_s()
1000.0
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from companion.atomic import atomic_write_bytes

__all__ = ["AnchoredClock", "ReplayCache", "ReplayCacheFullError"]

log = logging.getLogger(__name__)

_FILE_VERSION: Final = 1


class AnchoredClock:
    """Unix time, s, that never goes back: the wall clock at the anchor plus the monotonic
    time since. Re-anchored to the wall clock only when that runs ahead by more than
    ``forward_step_s`` (set after boot). ``floor_s``: the clock starts no earlier."""

    def __init__(
        self,
        *,
        floor_s: float = 0.0,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
        forward_step_s: float = 1.0,
    ) -> None:
        self._wall = wall
        self._monotonic = monotonic
        self._forward_step_s = forward_step_s
        self._anchor_s = max(wall(), floor_s)
        self._anchor_mono_s = monotonic()

    def now_s(self) -> float:
        ref_s = self._anchor_s + (self._monotonic() - self._anchor_mono_s)
        wall_s = self._wall()
        if wall_s > ref_s + self._forward_step_s:
            self._anchor_s, self._anchor_mono_s = wall_s, self._monotonic()
            return wall_s
        return ref_s


class ReplayCacheFullError(Exception):
    """``max_nonces`` unexpired nonces are held; a new request is refused."""


class ReplayCache:
    """Accepted nonces and their request times, persisted in ``path`` (``None``: memory only).

    :meth:`floor_s` is the newest reference time or request time the file records, the
    :class:`AnchoredClock`'s floor. Thread-safe.
    """

    def __init__(self, path: Path | None, *, max_nonces: int = 4096) -> None:
        if max_nonces < 1:
            raise ValueError("max_nonces must be at least 1")
        self._path = path
        self._max_nonces = max_nonces
        self._lock = threading.Lock()
        self._seen: dict[str, float] = {}
        self._floor_s = 0.0
        if path is not None:
            self._load(path)

    def __len__(self) -> int:
        with self._lock:
            return len(self._seen)

    @property
    def floor_s(self) -> float:
        return self._floor_s

    def _load(self, path: Path) -> None:
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            return
        try:
            data = json.loads(raw)
            if not isinstance(data, dict) or data.get("version") != _FILE_VERSION:
                raise ValueError("unknown format")
            ref_s = float(data["reference_s"])
            seen = {str(n): float(t) for n, t in dict(data["nonces"]).items()}
            if not math.isfinite(ref_s) or not all(math.isfinite(t) for t in seen.values()):
                raise ValueError("non-finite time")
        except (ValueError, TypeError, KeyError, RecursionError) as exc:
            # Unreadable: nothing is known to have been accepted, but requests signed before
            # now are refused by the skew check only if the clock is right; say so.
            log.error("replay cache %s unreadable (%s); starting empty", path, exc)
            return
        self._seen = seen
        self._floor_s = max([ref_s, *seen.values()])

    def check_and_add(self, nonce: str, ts_s: float, now_s: float, max_skew_s: float) -> bool:
        """Record ``nonce`` (request time ``ts_s``) unless already seen; ``False`` if seen.
        Forgets nonces whose ``ts`` is older than ``now_s - max_skew_s`` and persists the set
        before returning ``True``.

        :raises ReplayCacheFullError: ``max_nonces`` unexpired nonces are held.
        :raises OSError: the file cannot be written (the nonce is then not recorded).
        """
        with self._lock:
            if nonce in self._seen:
                return False
            oldest_s = now_s - max_skew_s
            kept = {n: t for n, t in self._seen.items() if t >= oldest_s}
            if len(kept) >= self._max_nonces:
                raise ReplayCacheFullError(f"{self._max_nonces} nonces held")
            kept[nonce] = ts_s
            if self._path is not None:
                self._write(self._path, kept, now_s)
            self._seen = kept
            self._floor_s = max(self._floor_s, now_s, ts_s)
            return True

    @staticmethod
    def _write(path: Path, seen: dict[str, float], now_s: float) -> None:
        data: dict[str, Any] = {"version": _FILE_VERSION, "reference_s": now_s, "nonces": seen}
        atomic_write_bytes(path, json.dumps(data, separators=(",", ":")).encode("ascii"))
