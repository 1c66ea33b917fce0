"""Request signing of the mission API: the per-vehicle token, canonical JSON and HMAC.

A request that can move the vehicle carries an ``auth`` block (body fields as in
:mod:`companion.wire.mission`)::

    {"v": 1, "cmd": "drop", "vehicle": "drone1", "mass_kg": 0.095, ...,
     "auth": {"ts": 1767225600.123, "nonce": "9f1c...", "mac": "<64 hex digits>"}}

``mac`` is HMAC-SHA256, keyed with the vehicle's token, over the canonical JSON (sorted keys,
no whitespace, ASCII only, no NaN) of ``{"body": <request without "auth">, "nonce": ...,
"ts": ...}``. The whole body is covered, so neither the command (``cmd``), its parameters nor
the vehicle name (``vehicle``) can be changed without breaking the MAC; ``ts`` (Unix time,
seconds) and ``nonce`` are covered too. The mission client signs with :func:`sign_request`;
the daemon verifies with ``companion.daemon.auth.RequestAuthenticator``, which also checks
the timestamp's skew and remembers nonces.

Replies are bound to their request: a daemon with a token adds ``"auth": {"mac": …}`` to the
reply of a request whose MAC it verified, HMAC-SHA256 over ``companion-reply-v1\n`` and the
canonical JSON of ``{"reply": <reply without "auth">, "request_mac": <the request's mac>}``
(:func:`sign_reply`). The mission client accepts a reply to a signed request only if
:func:`verify_reply` holds with its own request's MAC, so a reply cannot be forged, nor one
reply passed off as the answer to another request. The prefix keeps a reply MAC from ever
being valid as a request MAC.

The token lives in a file readable only by its owner (:func:`load_token`). It is never
passed on a command line and never logged: hold it in a :class:`Secret`, whose ``repr`` and
``str`` are redacted.

>>> token = b"0123456789abcdef0123456789abcdef"
>>> body = {"v": 1, "cmd": "drop", "vehicle": "drone1", "mass_kg": 0.095}
>>> signed = sign_request(body, token, now_s=1000.0, nonce="n" * 16)
>>> signed["auth"]["mac"] == request_mac(token, body, 1000.0, "n" * 16)
True
>>> Secret(token)
Secret('<redacted>')
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import secrets
import stat
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final, NoReturn

from companion.errors import ConfigError

__all__ = [
    "AUTH_FIELD",
    "MAC_HEX_CHARS",
    "MAX_TOKEN_FILE_BYTES",
    "MIN_TOKEN_BYTES",
    "NONCE_MAX_CHARS",
    "NONCE_MIN_CHARS",
    "Secret",
    "TokenFileError",
    "canonical_json",
    "key_bytes",
    "load_secret",
    "load_token",
    "reply_mac",
    "request_mac",
    "sign_reply",
    "sign_request",
    "verify_reply",
]

#: Key of the auth block in a request body.
AUTH_FIELD: Final = "auth"
#: Shortest token :func:`load_token` accepts (bytes after stripping whitespace). 32 hex digits
#: (``openssl rand -hex 16``) are 128 bits.
MIN_TOKEN_BYTES: Final = 16
#: Largest token file :func:`load_token` reads, bytes.
MAX_TOKEN_FILE_BYTES: Final = 4096
#: Length limits of ``auth.nonce``, characters.
NONCE_MIN_CHARS: Final = 16
NONCE_MAX_CHARS: Final = 128
#: Length of ``auth.mac``: SHA-256 in hex.
MAC_HEX_CHARS: Final = 64
#: Domain prefix of a reply MAC's message (a request MAC's message starts with ``{``).
_REPLY_DOMAIN: Final = b"companion-reply-v1\n"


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

    # unhashable on purpose; typeshed declares __hash__ a method, so None needs the ignore
    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> NoReturn:
        raise TypeError("a Secret cannot be pickled")


def key_bytes(token: bytes | Secret) -> bytes:
    """The HMAC key of ``token``; ``ValueError`` if it is empty."""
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


def request_mac(key: bytes, body: Mapping[str, Any], ts: float, nonce: str) -> str:
    """HMAC-SHA256 (hex) of ``body`` without its ``auth`` block, with ``ts`` and ``nonce``.

    Raises ``TypeError`` or ``ValueError`` for a body that has no canonical JSON form.
    """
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
    key = key_bytes(token)
    ts = float(time.time() if now_s is None else now_s)
    if not math.isfinite(ts):
        raise ValueError("now_s must be finite")
    nonce = secrets.token_hex(16) if nonce is None else nonce
    if not NONCE_MIN_CHARS <= len(nonce) <= NONCE_MAX_CHARS:
        raise ValueError(f"nonce must have {NONCE_MIN_CHARS}..{NONCE_MAX_CHARS} characters")
    signed = {k: v for k, v in body.items() if k != AUTH_FIELD}
    if vehicle is not None and signed.setdefault("vehicle", vehicle) != vehicle:
        raise ValueError(f"body names vehicle {signed['vehicle']!r}, not {vehicle!r}")
    signed[AUTH_FIELD] = {"ts": ts, "nonce": nonce, "mac": request_mac(key, signed, ts, nonce)}
    return signed


def reply_mac(key: bytes, reply: Mapping[str, Any], request_mac_hex: str) -> str:
    """HMAC-SHA256 (hex) of ``reply`` without its ``auth`` block, bound to the request whose
    MAC is ``request_mac_hex``. Raises ``TypeError``/``ValueError`` for a reply that has no
    canonical JSON form (NaN: the server sends ``null`` instead)."""
    unsigned = {k: v for k, v in reply.items() if k != AUTH_FIELD}
    message = _REPLY_DOMAIN + canonical_json({"reply": unsigned, "request_mac": request_mac_hex})
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def sign_reply(
    reply: Mapping[str, Any], token: bytes | Secret, request_mac_hex: str
) -> dict[str, Any]:
    """A copy of ``reply`` with ``"auth": {"mac": …}`` bound to the request's MAC.

    >>> token = b"0123456789abcdef0123456789abcdef"
    >>> r = sign_reply({"accepted": True, "code": "ok"}, token, "ab" * 32)
    >>> verify_reply(r, token, "ab" * 32), verify_reply(r, token, "cd" * 32)
    (True, False)
    """
    signed = {k: v for k, v in reply.items() if k != AUTH_FIELD}
    signed[AUTH_FIELD] = {"mac": reply_mac(key_bytes(token), signed, request_mac_hex)}
    return signed


def verify_reply(reply: Mapping[str, Any], token: bytes | Secret, request_mac_hex: str) -> bool:
    """Whether ``reply`` carries a valid MAC bound to the request whose MAC is
    ``request_mac_hex`` (constant-time compare)."""
    auth = reply.get(AUTH_FIELD)
    mac = auth.get("mac") if isinstance(auth, Mapping) else None
    if not isinstance(mac, str) or len(mac) != MAC_HEX_CHARS:
        return False
    try:
        expected = reply_mac(key_bytes(token), reply, request_mac_hex)
    except (TypeError, ValueError, RecursionError):
        return False
    return hmac.compare_digest(expected.encode("ascii"), mac.encode("utf-8", "replace"))
