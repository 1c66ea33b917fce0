"""The mission API's request authenticator: the daemon side of request signing.

The signature scheme (canonical JSON, HMAC-SHA256, the token file) is
:mod:`companion.wire.signing`, shared with the mission client. The daemon checks each request
with :class:`RequestAuthenticator`; its refusal codes are ``unauthenticated`` (no or malformed
``auth`` block), ``bad_token`` (MAC mismatch: wrong token, tampered body, or signed for another
vehicle), ``replayed`` (a nonce already seen, or ``ts`` further than ``max_skew_s`` from the
daemon's reference clock, :class:`companion.daemon.replay.AnchoredClock`) and ``malformed`` (a body
that has no canonical JSON form). Accepted nonces are kept in a
:class:`companion.daemon.replay.ReplayCache`, persisted in the state directory by the daemon
(:func:`authenticator_from_config`). A checker built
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
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from companion.daemon.replay import AnchoredClock, ReplayCache, ReplayCacheFullError
from companion.errors import ConfigError
from companion.wire.mission import ReplyCode
from companion.wire.signing import (
    AUTH_FIELD,
    MAC_HEX_CHARS,
    NONCE_MAX_CHARS,
    NONCE_MIN_CHARS,
    Secret,
    key_bytes,
    load_secret,
    request_mac,
    sign_reply,
)

if TYPE_CHECKING:
    from companion.config import AuthConfig

__all__ = [
    "REFUSAL_BAD_TOKEN",
    "REFUSAL_MALFORMED",
    "REFUSAL_REPLAYED",
    "REFUSAL_UNAUTHENTICATED",
    "AuthResult",
    "RequestAuthenticator",
    "authenticator_from_config",
    "token_path",
]

logger = logging.getLogger(__name__)

REFUSAL_UNAUTHENTICATED: Final = ReplyCode.UNAUTHENTICATED
REFUSAL_BAD_TOKEN: Final = ReplyCode.BAD_TOKEN
REFUSAL_REPLAYED: Final = ReplyCode.REPLAYED
REFUSAL_MALFORMED: Final = ReplyCode.MALFORMED


@dataclass(frozen=True, slots=True)
class AuthResult:
    """The outcome of a check: ``code`` ``None`` when authentic and fresh; ``why`` a short
    reason (no secret, no body content); ``request_mac`` the request's MAC when it verified
    (also for a replay: the reply is then still bound to the request)."""

    code: ReplyCode | None
    why: str
    request_mac: str | None = None


class RequestAuthenticator:
    """Checks a request's ``auth`` block; ``authenticator(body)`` returns a refusal code or
    ``None`` when the request is authentic and fresh (:meth:`check` also says why).

    token: the vehicle's token. max_skew_s: in (0, 300], s — largest accepted difference
    between the request's ``ts`` and ``clock()``. replay: the nonce cache (default: in
    memory, ``max_nonces`` 4096); when it is full, new requests are refused (``"replayed"``)
    rather than an unexpired nonce forgotten. vehicle: this vehicle's name; when given, a body
    whose signed ``"vehicle"`` field is missing or differs is refused (``"bad_token"``).
    clock: the reference time, Unix s (default: an :class:`AnchoredClock` that starts no
    earlier than the cache's floor).

    Order of checks: well-formed ``auth`` → MAC (constant-time compare) → ``ts`` skew →
    nonce. Only requests with a valid MAC reach the nonce cache, so someone without the token
    cannot fill it. Thread-safe.
    """

    def __init__(
        self,
        token: bytes | Secret,
        *,
        max_skew_s: float = 5.0,
        replay: ReplayCache | None = None,
        vehicle: str | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._key = Secret(key_bytes(token))
        if not 0.0 < max_skew_s <= 300.0:
            raise ValueError("max_skew_s must be in (0, 300] s")
        self._max_skew_s = float(max_skew_s)
        self._replay = replay if replay is not None else ReplayCache(None)
        self._vehicle = vehicle
        self._clock = clock or AnchoredClock(floor_s=self._replay.floor_s).now_s

    def __repr__(self) -> str:
        return (
            f"RequestAuthenticator(token=<redacted>, max_skew_s={self._max_skew_s}, "
            f"vehicle={self._vehicle!r})"
        )

    @property
    def remembered_nonces(self) -> int:
        """How many nonces are held right now."""
        return len(self._replay)

    def __call__(self, body: Mapping[str, Any]) -> ReplyCode | None:
        return self.check(body).code

    def sign_reply(self, reply: Mapping[str, Any], request_mac_hex: str) -> dict[str, Any]:
        """``reply`` with its MAC bound to the request (``companion.wire.signing``)."""
        return sign_reply(reply, self._key, request_mac_hex)

    def check(self, body: Mapping[str, Any]) -> AuthResult:
        if not isinstance(body, Mapping):
            return AuthResult(REFUSAL_MALFORMED, "body is not a JSON object")
        auth = body.get(AUTH_FIELD)
        if auth is None:
            return AuthResult(REFUSAL_UNAUTHENTICATED, "no auth block")
        if not isinstance(auth, Mapping):
            return AuthResult(REFUSAL_UNAUTHENTICATED, "auth is not an object")
        ts, nonce, mac = auth.get("ts"), auth.get("nonce"), auth.get("mac")
        if isinstance(ts, bool) or not isinstance(ts, int | float) or not math.isfinite(ts):
            return AuthResult(REFUSAL_UNAUTHENTICATED, "auth.ts is not a finite number")
        if not isinstance(nonce, str) or not NONCE_MIN_CHARS <= len(nonce) <= NONCE_MAX_CHARS:
            return AuthResult(
                REFUSAL_UNAUTHENTICATED, "auth.nonce is not a 16..128 character string"
            )
        if not isinstance(mac, str) or len(mac) != MAC_HEX_CHARS:
            return AuthResult(REFUSAL_UNAUTHENTICATED, "auth.mac is not 64 hex digits")
        try:
            expected = request_mac(self._key.reveal(), body, float(ts), nonce)
        except (TypeError, ValueError, RecursionError):
            return AuthResult(REFUSAL_MALFORMED, "body has no canonical JSON form")
        if not hmac.compare_digest(expected.encode("ascii"), mac.encode("utf-8", "replace")):
            return AuthResult(REFUSAL_BAD_TOKEN, "MAC mismatch")
        if self._vehicle is not None and body.get("vehicle") != self._vehicle:
            return AuthResult(
                REFUSAL_BAD_TOKEN, f"request is not signed for vehicle {self._vehicle!r}"
            )
        now_s = self._clock()
        skew_s = float(ts) - now_s
        if abs(skew_s) > self._max_skew_s:
            why = f"timestamp {skew_s:+.3f} s from the daemon's clock (max ±{self._max_skew_s:g} s)"
            return AuthResult(REFUSAL_REPLAYED, why, expected)
        try:
            fresh = self._replay.check_and_add(nonce, float(ts), now_s, self._max_skew_s)
        except ReplayCacheFullError:
            return AuthResult(REFUSAL_REPLAYED, "nonce cache full; refusing", expected)
        except OSError as exc:  # not recorded, so not accepted
            logger.error("replay cache not written: %s", exc)
            return AuthResult(ReplyCode.INTERNAL, "replay cache not written", expected)
        if not fresh:
            return AuthResult(REFUSAL_REPLAYED, "nonce already seen", expected)
        return AuthResult(None, "ok", expected)


def token_path(cfg: AuthConfig, env: Mapping[str, str] | None = None) -> Path | None:
    """The token file: ``auth.token_file``, else ``$CONFIGURATION_DIRECTORY/mission.token``
    under systemd (``ConfigurationDirectory=companion``: ``/etc/companion/mission.token``),
    else ``None``."""
    env = os.environ if env is None else env
    if cfg.token_file is not None:
        return cfg.token_file
    if env.get("CONFIGURATION_DIRECTORY"):
        return Path(env["CONFIGURATION_DIRECTORY"].split(":")[0]) / "mission.token"
    return None


def authenticator_from_config(
    cfg: AuthConfig, *, vehicle: str, state_dir: Path
) -> RequestAuthenticator | None:
    """The daemon's authenticator, or ``None`` when ``auth.required = false`` and no token
    file is configured (or the systemd default path, :func:`token_path`, does not exist).

    :raises ConfigError: ``auth.required`` and no token file configured; the token file is
        missing or unsafe (:class:`companion.wire.signing.TokenFileError`).
    """
    path = token_path(cfg)
    if path is not None and cfg.token_file is None and not cfg.required and not path.exists():
        path = None  # the systemd default path is optional when auth is explicitly off
    if path is None:
        if cfg.required:
            raise ConfigError(
                "auth.required is true but no token file is configured: set auth.token_file "
                "(docs/deployment.md, section 3), or set auth.required = false to run the "
                "mission API without authentication (loopback development only)"
            )
        return None
    secret = load_secret(path)
    state_dir.mkdir(parents=True, exist_ok=True)
    replay = ReplayCache(state_dir / f"replay-{vehicle}.json", max_nonces=cfg.max_nonces)
    return RequestAuthenticator(secret, max_skew_s=cfg.max_skew_s, replay=replay, vehicle=vehicle)
