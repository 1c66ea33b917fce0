"""The mission API's request authenticator: the daemon side of request signing.

The signature scheme (canonical JSON, HMAC-SHA256, the token file) is
:mod:`companion.wire.signing`, shared with the mission client. The daemon checks each request
with :class:`RequestAuthenticator`; its refusal codes are ``unauthenticated`` (no or malformed
``auth`` block), ``bad_token`` (MAC mismatch: wrong token, tampered body, or signed for another
vehicle), ``replayed`` (a nonce already seen, or ``ts`` further than ``max_skew_s`` from the
daemon's clock) and ``malformed`` (a body that has no canonical JSON form). A checker built
with ``vehicle="drone1"`` requires the body's ``vehicle`` to be ``"drone1"``, so a request
signed for one vehicle cannot be replayed at another even if both shared a token.

>>> from companion.wire.signing import sign_request
>>> token = b"0123456789abcdef0123456789abcdef"
>>> check = RequestAuthenticator(token, vehicle="drone1", clock=lambda: 1000.0)
>>> body = {"v": 1, "cmd": "drop", "vehicle": "drone1", "mass_kg": 0.095}
>>> signed = sign_request(body, token, now_s=1000.0)
>>> check(signed) is None
True
>>> check(signed)
<ReplyCode.REPLAYED: 'replayed'>
>>> check(sign_request({**body, "vehicle": "drone2"}, token, now_s=1000.0))
<ReplyCode.BAD_TOKEN: 'bad_token'>
>>> check(body)
<ReplyCode.UNAUTHENTICATED: 'unauthenticated'>
"""

from __future__ import annotations

import hmac
import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from typing import Any, Final

from companion.wire.mission import ReplyCode
from companion.wire.signing import (
    AUTH_FIELD,
    MAC_HEX_CHARS,
    NONCE_MAX_CHARS,
    NONCE_MIN_CHARS,
    Secret,
    key_bytes,
    request_mac,
)

__all__ = [
    "REFUSAL_BAD_TOKEN",
    "REFUSAL_MALFORMED",
    "REFUSAL_REPLAYED",
    "REFUSAL_UNAUTHENTICATED",
    "RequestAuthenticator",
]

logger = logging.getLogger(__name__)

REFUSAL_UNAUTHENTICATED: Final = ReplyCode.UNAUTHENTICATED
REFUSAL_BAD_TOKEN: Final = ReplyCode.BAD_TOKEN
REFUSAL_REPLAYED: Final = ReplyCode.REPLAYED
REFUSAL_MALFORMED: Final = ReplyCode.MALFORMED


class RequestAuthenticator:
    """Checks a request's ``auth`` block; ``authenticator(body)`` returns a refusal code or
    ``None`` when the request is authentic and fresh.

    token: the vehicle's token. max_skew_s: in (0, 300], s — largest accepted difference
    between the request's ``ts`` and ``clock()``. replay_window_s: s, how long an accepted
    nonce is remembered; at least ``2 * max_skew_s`` (the default), so a nonce is remembered
    for as long as its ``ts`` could still pass the skew check. max_nonces: cap on remembered
    nonces; when it is reached, new requests are refused (``"replayed"``) rather than an
    unexpired nonce forgotten. vehicle: this vehicle's name; when given, a body whose signed
    ``"vehicle"`` field is missing or differs is refused (``"bad_token"``). clock: Unix time,
    s.

    Order of checks: well-formed ``auth`` → MAC (constant-time compare) → ``ts`` skew →
    nonce. Only requests with a valid MAC reach the nonce cache, so someone without the token
    cannot fill it. Thread-safe: zenoh calls queryable callbacks on its own threads.
    """

    def __init__(
        self,
        token: bytes | Secret,
        *,
        max_skew_s: float = 5.0,
        replay_window_s: float | None = None,
        max_nonces: int = 4096,
        vehicle: str | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._key = Secret(key_bytes(token))
        if not 0.0 < max_skew_s <= 300.0:
            raise ValueError("max_skew_s must be in (0, 300] s")
        window_s = 2.0 * max_skew_s if replay_window_s is None else replay_window_s
        if window_s < 2.0 * max_skew_s:
            raise ValueError("replay_window_s must be at least 2 * max_skew_s")
        if max_nonces < 1:
            raise ValueError("max_nonces must be at least 1")
        self._max_skew_s = float(max_skew_s)
        self._window_s = float(window_s)
        self._max_nonces = max_nonces
        self._vehicle = vehicle
        self._clock = clock
        self._lock = threading.Lock()
        # nonce -> clock time after which it may be forgotten; insertion order ≈ expiry order.
        self._seen: OrderedDict[str, float] = OrderedDict()

    def __repr__(self) -> str:
        return (
            f"RequestAuthenticator(token=<redacted>, max_skew_s={self._max_skew_s}, "
            f"replay_window_s={self._window_s}, vehicle={self._vehicle!r})"
        )

    @property
    def remembered_nonces(self) -> int:
        """How many nonces are held right now (bounded by ``max_nonces``)."""
        with self._lock:
            return len(self._seen)

    def __call__(self, body: Mapping[str, Any]) -> ReplyCode | None:
        code, why = self._check(body)
        if code is not None:
            logger.warning("request refused: %s (%s)", code, why)
        return code

    def _check(self, body: Mapping[str, Any]) -> tuple[ReplyCode | None, str]:
        if not isinstance(body, Mapping):
            return REFUSAL_MALFORMED, "body is not a JSON object"
        auth = body.get(AUTH_FIELD)
        if auth is None:
            return REFUSAL_UNAUTHENTICATED, "no auth block"
        if not isinstance(auth, Mapping):
            return REFUSAL_UNAUTHENTICATED, "auth is not an object"
        ts, nonce, mac = auth.get("ts"), auth.get("nonce"), auth.get("mac")
        if isinstance(ts, bool) or not isinstance(ts, int | float) or not math.isfinite(ts):
            return REFUSAL_UNAUTHENTICATED, "auth.ts is not a finite number"
        if not isinstance(nonce, str) or not NONCE_MIN_CHARS <= len(nonce) <= NONCE_MAX_CHARS:
            return REFUSAL_UNAUTHENTICATED, "auth.nonce is not a 16..128 character string"
        if not isinstance(mac, str) or len(mac) != MAC_HEX_CHARS:
            return REFUSAL_UNAUTHENTICATED, "auth.mac is not 64 hex digits"
        try:
            expected = request_mac(self._key.reveal(), body, float(ts), nonce)
        except (TypeError, ValueError):
            return REFUSAL_MALFORMED, "body has no canonical JSON form"
        if not hmac.compare_digest(expected.encode("ascii"), mac.encode("utf-8")):
            return REFUSAL_BAD_TOKEN, "MAC mismatch"
        if self._vehicle is not None and body.get("vehicle") != self._vehicle:
            return REFUSAL_BAD_TOKEN, f"request is not signed for vehicle {self._vehicle!r}"
        now_s = self._clock()
        skew_s = float(ts) - now_s
        if abs(skew_s) > self._max_skew_s:
            return (
                REFUSAL_REPLAYED,
                f"timestamp {skew_s:+.3f} s from now (max ±{self._max_skew_s} s)",
            )
        with self._lock:
            self._expire(now_s)
            if nonce in self._seen:
                return REFUSAL_REPLAYED, f"nonce {nonce[:16]}… already seen"
            if len(self._seen) >= self._max_nonces:
                return REFUSAL_REPLAYED, f"nonce cache full ({self._max_nonces}); refusing"
            self._seen[nonce] = now_s + self._window_s
        return None, "ok"

    def _expire(self, now_s: float) -> None:
        while self._seen:
            nonce, expires_s = next(iter(self._seen.items()))
            if expires_s > now_s:
                break
            del self._seen[nonce]
