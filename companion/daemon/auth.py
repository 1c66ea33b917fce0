"""Per-vehicle token, request signing and the mission API's request authenticator.

Every mission request that can move the vehicle carries an ``auth`` block (body fields as in
``companion/wire/mission.py``)::

    {"v": 1, "cmd": "drop", "vehicle": "drone1", "mass_kg": 0.095, ...,
     "auth": {"ts": 1767225600.123, "nonce": "9f1c...", "mac": "<64 hex digits>"}}

``mac`` is HMAC-SHA256, keyed with the vehicle's token, over the canonical JSON (sorted keys,
no whitespace, ASCII only, no NaN) of ``{"body": <request without "auth">, "nonce": ...,
"ts": ...}``. The whole body is covered, so neither the command (``cmd``), its parameters nor
the vehicle name (``vehicle``) can be changed without breaking the MAC; ``ts`` (Unix time,
seconds) and ``nonce`` are covered too. A checker built with ``vehicle="drone1"`` requires the
body's ``vehicle`` to be ``"drone1"``, so a request signed for one vehicle cannot be replayed
at another even if both shared a token.

The daemon checks each request with :class:`RequestAuthenticator`; its refusal codes are
``"unauthenticated"`` (no or malformed ``auth`` block), ``"bad_token"`` (MAC mismatch: wrong
token, tampered body, or signed for another vehicle), ``"replayed"`` (a nonce already seen,
or ``ts`` further than ``max_skew_s`` from the daemon's clock) and ``"malformed"`` (a body
that has no canonical JSON form).

The token lives in a file readable only by the service user (:func:`load_token`). It is never
passed on a command line and never logged: hold it in a :class:`Secret`, whose ``repr`` and
``str`` are redacted.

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
>>> Secret(token)
Secret('<redacted>')
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import math
import os
import secrets
import stat
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Final, NoReturn

from companion.errors import ConfigError
from companion.wire.mission import ReplyCode

__all__ = [
    "AUTH_FIELD",
    "MIN_TOKEN_BYTES",
    "REFUSAL_BAD_TOKEN",
    "REFUSAL_MALFORMED",
    "REFUSAL_REPLAYED",
    "REFUSAL_UNAUTHENTICATED",
    "RequestAuthenticator",
    "Secret",
    "TokenFileError",
    "canonical_json",
    "load_secret",
    "load_token",
    "sign_request",
]

logger = logging.getLogger(__name__)

#: Key of the auth block in a request body.
AUTH_FIELD: Final = "auth"
#: Shortest token :func:`load_token` accepts (bytes after stripping whitespace). 32 hex digits
#: (``openssl rand -hex 16``) are 128 bits.
MIN_TOKEN_BYTES: Final = 16
#: Largest token file :func:`load_token` reads, bytes.
MAX_TOKEN_FILE_BYTES: Final = 4096

REFUSAL_UNAUTHENTICATED: Final = ReplyCode.UNAUTHENTICATED
REFUSAL_BAD_TOKEN: Final = ReplyCode.BAD_TOKEN
REFUSAL_REPLAYED: Final = ReplyCode.REPLAYED
REFUSAL_MALFORMED: Final = ReplyCode.MALFORMED

_NONCE_MIN_CHARS: Final = 16
_NONCE_MAX_CHARS: Final = 128
_MAC_HEX_CHARS: Final = 64


class TokenFileError(ConfigError):
    """The token file is missing, unsafe (permissions, owner, type) or empty.

    ``path`` is the file; the message never contains the file's content.
    """

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"token file {path}: {message}")
        self.path = path


class Secret:
    """Bytes that must not leak: ``repr``/``str``/f-strings show ``<redacted>``.

    ``reveal()`` returns the bytes. Equality is constant-time; a ``Secret`` is not hashable
    and cannot be pickled (so it never lands in a cache or a crash dump by accident).

    >>> s = Secret(b"hunter2hunter2hunter2")
    >>> f"{s}", repr(s), s.reveal()[:6]
    ('<redacted>', "Secret('<redacted>')", b'hunter')
    """

    __slots__ = ("_value",)

    def __init__(self, value: bytes) -> None:
        if not isinstance(value, bytes | bytearray):
            raise TypeError("Secret holds bytes")
        self._value = bytes(value)

    def reveal(self) -> bytes:
        """The secret bytes (do not log them)."""
        return self._value

    def __len__(self) -> int:
        return len(self._value)

    def __repr__(self) -> str:
        return "Secret('<redacted>')"

    def __str__(self) -> str:
        return "<redacted>"

    def __format__(self, format_spec: str) -> str:
        return "<redacted>"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Secret):
            return NotImplemented
        return hmac.compare_digest(self._value, other._value)

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> NoReturn:
        raise TypeError("a Secret cannot be pickled")


def _as_key(token: bytes | Secret) -> bytes:
    key = token.reveal() if isinstance(token, Secret) else bytes(token)
    if not key:
        raise ValueError("the token is empty")
    return key


def load_secret(path: str | Path) -> Secret:
    """Read the per-vehicle token from ``path`` and wrap it in a :class:`Secret`.

    Refuses (:class:`TokenFileError`) a file that is not a regular file (symlinks are not
    followed), is not owned by the current effective user, has any group or other permission
    bit set (it must be ``0600`` or ``0400``), is larger than 4 KiB, or holds fewer than
    :data:`MIN_TOKEN_BYTES` bytes once surrounding whitespace is stripped. Checks run on the
    opened descriptor, so the file cannot be swapped between check and read.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NOCTTY)
    except FileNotFoundError as exc:
        raise TokenFileError(p, "does not exist") from exc
    except OSError as exc:
        raise TokenFileError(p, f"cannot be opened ({exc.strerror}; symlinks are refused)") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise TokenFileError(p, "is not a regular file")
        euid = os.geteuid()
        if st.st_uid != euid:
            raise TokenFileError(
                p, f"is owned by uid {st.st_uid}, not by the service user (uid {euid})"
            )
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise TokenFileError(
                p,
                f"has mode {mode:04o}; it must be readable by its owner only (chmod 600 {p})",
            )
        if st.st_size > MAX_TOKEN_FILE_BYTES:
            raise TokenFileError(p, f"is larger than {MAX_TOKEN_FILE_BYTES} bytes")
        raw = os.read(fd, MAX_TOKEN_FILE_BYTES + 1)
    finally:
        os.close(fd)
    token = raw.strip()
    if not token:
        raise TokenFileError(p, "is empty")
    if len(token) < MIN_TOKEN_BYTES:
        raise TokenFileError(
            p, f"holds {len(token)} bytes; at least {MIN_TOKEN_BYTES} are required"
        )
    return Secret(token)


def load_token(path: str | Path) -> bytes:
    """Read the per-vehicle token (see :func:`load_secret` for what is refused)."""
    return load_secret(path).reveal()


def canonical_json(value: Any) -> bytes:
    """Canonical JSON: sorted keys, no whitespace, ASCII only; NaN/inf refused.

    >>> canonical_json({"b": 1, "a": [1.5, "é"]})
    b'{"a":[1.5,"\\\\u00e9"],"b":1}'
    """
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    ).encode("ascii")


def _mac(key: bytes, body: Mapping[str, Any], ts: float, nonce: str) -> str:
    unsigned = {k: v for k, v in body.items() if k != AUTH_FIELD}
    message = canonical_json({"body": unsigned, "nonce": nonce, "ts": ts})
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def sign_request(
    body: Mapping[str, Any],
    token: bytes | Secret,
    *,
    vehicle: str | None = None,
    now_s: float | None = None,
    nonce: str | None = None,
) -> dict[str, Any]:
    """Return a copy of ``body`` with an ``auth`` block ``{ts, nonce, mac}``.

    ``vehicle``: when given, set as the body's ``"vehicle"`` field before signing
    (``ValueError`` if the body already names another vehicle). ``now_s``: Unix time in
    seconds (default ``time.time()``).
    ``nonce``: 16 to 128 characters, unique per request (default 32 random hex digits). Any
    ``auth`` already in ``body`` is replaced. Raises ``ValueError`` for an empty token, a bad
    nonce, or a body that has no canonical JSON form (NaN, non-string keys, ...).
    """
    key = _as_key(token)
    ts = float(time.time() if now_s is None else now_s)
    if not math.isfinite(ts):
        raise ValueError("now_s must be finite")
    nonce = secrets.token_hex(16) if nonce is None else nonce
    if not _NONCE_MIN_CHARS <= len(nonce) <= _NONCE_MAX_CHARS:
        raise ValueError(f"nonce must have {_NONCE_MIN_CHARS}..{_NONCE_MAX_CHARS} characters")
    signed = {k: v for k, v in body.items() if k != AUTH_FIELD}
    if vehicle is not None and signed.setdefault("vehicle", vehicle) != vehicle:
        raise ValueError(f"body names vehicle {signed['vehicle']!r}, not {vehicle!r}")
    signed[AUTH_FIELD] = {"ts": ts, "nonce": nonce, "mac": _mac(key, signed, ts, nonce)}
    return signed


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
        self._key = Secret(_as_key(token))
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
        if not isinstance(nonce, str) or not _NONCE_MIN_CHARS <= len(nonce) <= _NONCE_MAX_CHARS:
            return REFUSAL_UNAUTHENTICATED, "auth.nonce is not a 16..128 character string"
        if not isinstance(mac, str) or len(mac) != _MAC_HEX_CHARS:
            return REFUSAL_UNAUTHENTICATED, "auth.mac is not 64 hex digits"
        try:
            expected = _mac(self._key.reveal(), body, float(ts), nonce)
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
