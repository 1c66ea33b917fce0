"""Mission API client: ``takeoff``, ``goto``, ``drop``, ``identify``, ``land``, ``status``
(async + sync twins).

Each call opens a zenoh client session to the daemon (``connect``, loopback by default),
sends one query to ``companion/<vehicle>/<cmd>`` and waits up to ``timeout_s`` seconds for the
reply, which is sent when the command has finished. A refusal is *returned* (``accepted`` is
false, ``code`` says why); only a missing reply raises (:class:`MissionTimeoutError`,
:class:`MissionUnreachableError`).

Arguments are sent as given: a ``mass_kg`` that is not a number (a string, NaN — sent as the
string ``"NaN"``, since JSON has no NaN) reaches the daemon and is refused there as
``invalid_mass``, so the check that protects the vehicle is the daemon's, not the client's.

With ``token`` (the vehicle's secret, bytes; see :func:`read_token_file`), the request is
signed by ``companion.wire.signing.sign_request(body, token, vehicle=vehicle)`` before it is
sent (HMAC-SHA256 over canonical JSON with a timestamp and a nonce, the vehicle name bound in).
A daemon with a token requires that for every command, ``status`` included.

Replies are bound to the request: one whose ``request_id`` is not this request's is ignored
(another querier's, or a stray), and with a token a reply counts only if its MAC
(``companion.wire.signing.verify_reply``) is bound to this request's MAC — except a refusal
the daemon gives before it can verify a request (:data:`UNSIGNED_REFUSALS`: rate limited,
busy, oversized, malformed, unauthenticated, bad token), which carries no MAC and is
returned as the refusal it is. Anything else unsigned (an acceptance, a vehicle state)
raises :class:`MissionError` ``unverified_reply``.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import zenoh
from pydantic import ValidationError

from companion.errors import CompanionError
from companion.wire.mission import (
    API_VERSION,
    MAX_REQUEST_BYTES,
    DobSetting,
    DropReport,
    IdentifyReply,
    Reply,
    ReplyCode,
    StatusReply,
)
from companion.wire.session import open_session

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_TIMEOUT_S",
    "DEFAULT_VEHICLE",
    "UNSIGNED_REFUSALS",
    "MissionError",
    "MissionTimeoutError",
    "MissionUnreachableError",
    "abort",
    "abort_sync",
    "drop",
    "drop_sync",
    "goto",
    "goto_sync",
    "identify",
    "identify_sync",
    "land",
    "land_sync",
    "read_token_file",
    "request",
    "status",
    "status_sync",
    "takeoff",
    "takeoff_sync",
]

#: The daemon's mission-API endpoint (its zenoh listen endpoint).
DEFAULT_CONNECT = "tcp/127.0.0.1:7448"
DEFAULT_VEHICLE = "drone1"
#: Default reply timeout, s (a drop takes the 7.7 s window plus settling).
DEFAULT_TIMEOUT_S = 30.0

_R = TypeVar("_R", bound=Reply)

#: Pause before resending a request refused at the daemon's door, s (uniform in the range).
RETRY_PAUSE_S: tuple[float, float] = (0.02, 0.1)

#: Refusals a daemon with a token sends without a MAC (it cannot verify the request first).
UNSIGNED_REFUSALS: frozenset[str] = frozenset(
    {
        ReplyCode.RATE_LIMITED,
        ReplyCode.BUSY,
        ReplyCode.OVERSIZED,
        ReplyCode.MALFORMED,
        ReplyCode.UNAUTHENTICATED,
        ReplyCode.BAD_TOKEN,
    }
)


class MissionError(CompanionError):
    """The mission client got no usable reply; ``code`` is a client-side ReplyCode."""

    def __init__(self, code: ReplyCode, message: str) -> None:
        super().__init__(message)
        self.code = code


class MissionTimeoutError(MissionError):
    """No reply within the timeout (the daemon is there but did not answer in time)."""


class MissionUnreachableError(MissionError):
    """No daemon at the endpoint, or no queryable for the command."""


def read_token_file(path: str | os.PathLike[str]) -> bytes:
    """Read the vehicle token. Never log the result.

    Uses :func:`companion.wire.signing.load_token`, which refuses files readable by others and
    short tokens.

    :raises MissionError: code ``unauthenticated``, the file is unusable.
    """
    from companion.wire.signing import load_token  # on use, as in _sign

    try:
        token = load_token(Path(path))
    except (OSError, CompanionError) as exc:
        raise MissionError(ReplyCode.UNAUTHENTICATED, str(exc)) from exc
    if not token:
        raise MissionError(ReplyCode.UNAUTHENTICATED, f"token file {path} is empty")
    return token


def _json_compatible(value: Any) -> Any:
    """Non-finite floats as strings ("NaN", "Infinity"): standard JSON that can be signed.

    The daemon refuses them like any other non-number (``invalid_mass``).
    """
    if isinstance(value, float) and not math.isfinite(value):
        return json.dumps(value)
    if isinstance(value, dict):
        return {k: _json_compatible(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_compatible(v) for v in value]
    return value


def _sign(body: dict[str, Any], token: bytes, vehicle: str) -> dict[str, Any]:
    # Signing is imported only when a token is given (an unsigned client never loads it); if
    # it cannot be imported, a request that should be signed is refused, never sent unsigned.
    try:
        from companion.wire.signing import sign_request
    except ImportError as exc:
        raise MissionError(
            ReplyCode.UNAUTHENTICATED, "a token was given but companion.wire.signing is missing"
        ) from exc
    try:
        return sign_request(body, token, vehicle=vehicle)
    except ValueError as exc:
        raise MissionError(ReplyCode.INTERNAL, f"request cannot be signed: {exc}") from exc


@dataclass(frozen=True)
class _Binding:
    """What a reply must match: the request's id, and with a token its MAC."""

    request_id: str
    token: bytes | None = None
    request_mac: str | None = None

    def accepts(self, data: dict[str, Any]) -> bool | None:
        """``True``: the reply to this request; ``None``: a refusal the daemon sends before it
        has read or verified the request (no request id or no MAC: rate limited, busy, ...);
        ``False``: not this request's reply."""
        unsigned_refusal = (
            not data.get("accepted")
            and data.get("code") in UNSIGNED_REFUSALS
            and "auth" not in data
        )
        rid = data.get("request_id")
        if rid is None and unsigned_refusal:
            return None  # refused before the daemon read the request (busy, rate limited, ...)
        if rid != self.request_id:
            return False
        if self.token is None or self.request_mac is None:
            return True
        from companion.wire.signing import verify_reply

        if verify_reply(data, self.token, self.request_mac):
            return True
        return None if unsigned_refusal else False


def _query_blocking(
    key: str, payload: bytes, connect: str, timeout_s: float, binding: _Binding
) -> dict[str, Any]:
    try:
        session = open_session(connect=[connect], mode="client")
    except zenoh.ZError as exc:
        raise MissionUnreachableError(
            ReplyCode.UNREACHABLE, f"no daemon at {connect}: {exc}"
        ) from exc
    unsigned: dict[str, Any] | None = None
    ignored: list[str] = []
    try:
        t0_s = time.monotonic()
        replies = session.get(
            key, payload=payload, encoding=zenoh.Encoding.APPLICATION_JSON, timeout=timeout_s
        )
        for reply in replies:
            sample = reply.ok
            if sample is None:
                continue  # an error reply (e.g. zenoh's timeout); keep waiting for a sample
            try:
                data = json.loads(sample.payload.to_bytes())
            except (ValueError, RecursionError):
                ignored.append("not JSON")
                continue
            if not isinstance(data, dict):
                ignored.append("not a JSON object")
                continue
            match = binding.accepts(data)
            if match is True:
                return data
            if match is None:
                unsigned = unsigned or data
            else:
                ignored.append(f"not bound to this request (code {str(data.get('code'))[:32]!r})")
        elapsed_s = time.monotonic() - t0_s
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
    if unsigned is not None:
        return unsigned
    if ignored:
        raise MissionError(
            ReplyCode.UNVERIFIED_REPLY, f"no reply on {key} bound to this request: {ignored[0]}"
        )
    if elapsed_s >= 0.9 * timeout_s:
        raise MissionTimeoutError(ReplyCode.TIMEOUT, f"no reply on {key} within {timeout_s:g} s")
    raise MissionUnreachableError(ReplyCode.UNREACHABLE, f"no queryable answered on {key}")


async def request(
    cmd: str,
    args: dict[str, Any],
    *,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    token: bytes | None = None,
) -> dict[str, Any]:
    """Send one mission request and return the raw reply dict.

    :param cmd: ``takeoff``, ``drop``, ``goto``, ``identify``, ``land``, ``abort`` or
        ``status``.
    :param args: command fields (``{"mass_kg": 0.095}``), sent unchanged.
    :param timeout_s: reply timeout, s, > 0.
    :raises MissionTimeoutError: no reply in ``timeout_s``.
    :raises MissionUnreachableError: no daemon or no queryable.
    :raises MissionError: ``unverified_reply`` (module docstring), ``oversized``.

    A refusal at the daemon's door (``rate_limited``, or ``busy`` for too many requests in
    flight; neither read the request) is retried, freshly signed, after a random pause of
    :data:`RETRY_PAUSE_S` until ``timeout_s``; the last such refusal is returned. So a flood
    of bogus requests on a key delays a genuine one rather than refusing it.
    """
    if not timeout_s > 0:
        raise ValueError(f"timeout_s must be > 0 s, got {timeout_s}")
    unsigned: dict[str, Any] = {
        "v": API_VERSION,
        "cmd": cmd,
        "vehicle": vehicle,
        **_json_compatible(args),
        "request_id": uuid.uuid4().hex,
    }
    key = f"companion/{vehicle}/{cmd}"
    deadline_s = time.monotonic() + timeout_s
    while True:
        body, binding = unsigned, _Binding(unsigned["request_id"])
        if token is not None:  # signed per attempt: a retry is a fresh nonce and timestamp
            body = _sign(unsigned, token, vehicle)
            binding = _Binding(body["request_id"], token, body["auth"]["mac"])
        payload = json.dumps(body).encode()
        if len(payload) > MAX_REQUEST_BYTES:
            raise MissionError(
                ReplyCode.OVERSIZED, f"request of {len(payload)} B exceeds {MAX_REQUEST_BYTES} B"
            )
        left_s = max(0.05, deadline_s - time.monotonic())
        data = await asyncio.to_thread(_query_blocking, key, payload, connect, left_s, binding)
        pause_s = random.uniform(*RETRY_PAUSE_S)
        if not _retryable(data) or time.monotonic() + pause_s >= deadline_s - 0.1:
            return data
        await asyncio.sleep(pause_s)


def _retryable(data: dict[str, Any]) -> bool:
    """A refusal at the daemon's door (rate limit, requests in flight): the request was not
    read, so sending it again (freshly signed) cannot run it twice."""
    return (
        not data.get("accepted")
        and data.get("request_id") is None
        and data.get("code") in (ReplyCode.RATE_LIMITED, ReplyCode.BUSY)
    )


async def _typed(cmd: str, model: type[_R], args: dict[str, Any], common: dict[str, Any]) -> _R:
    data = await request(cmd, args, **common)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise MissionError(ReplyCode.MALFORMED, f"reply does not fit the schema: {exc}") from exc


async def takeoff(
    alt_m: float,
    *,
    take_control: bool = False,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = 60.0,
    token: bytes | None = None,
) -> Reply:
    """Take off and hover at ``alt_m`` metres; returns once hovering (or refused).
    ``take_control``: in the air, also from a HOLD the daemon did not command."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    args: dict[str, Any] = {"alt_m": alt_m}
    if take_control:
        args["take_control"] = True
    return await _typed("takeoff", Reply, args, common)


async def goto(
    x_m: float,
    y_m: float,
    alt_m: float | None = None,
    *,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = 60.0,
    token: bytes | None = None,
) -> Reply:
    """Fly to ``(x_m, y_m)`` metres (mocap frame) at ``alt_m``; ``unsupported`` if not offered."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    return await _typed("goto", Reply, {"x_m": x_m, "y_m": y_m, "alt_m": alt_m}, common)


async def drop(
    mass_kg: float,
    *,
    dob: DobSetting | None = None,
    method: str | None = None,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    token: bytes | None = None,
) -> DropReport:
    """Release a payload of ``mass_kg`` kilograms; returns the report after the 7.7 s window.

    ``dob``: ``None`` lets the daemon use its configured default (``control.dob``)."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    args = {"mass_kg": mass_kg, "dob": dob, "method": method}
    return await _typed("drop", DropReport, args, common)


async def identify(
    *,
    duration_s: float | None = None,
    amplitude: float | None = None,
    signal: str | None = None,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float | None = None,
    token: bytes | None = None,
) -> IdentifyReply:
    """Fly an identification excitation from the hover (``None``: the daemon's defaults);
    returns when it has ended, with the flight log path and the excitation's figures.
    ``timeout_s`` ``None``: the duration (or 600 s if none is given) plus 30 s."""
    wait_s = timeout_s if timeout_s is not None else (duration_s or 600.0) + 30.0
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": wait_s, "token": token}
    args = {"duration_s": duration_s, "amplitude": amplitude, "signal": signal}
    return await _typed("identify", IdentifyReply, args, common)


async def land(
    *,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = 60.0,
    token: bytes | None = None,
) -> Reply:
    """Land and disarm; returns once landed (or refused)."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    return await _typed("land", Reply, {}, common)


async def abort(
    *,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = 10.0,
    token: bytes | None = None,
) -> Reply:
    """Hand control back now (any running command replies ``aborted``); returns at once."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    return await _typed("abort", Reply, {}, common)


async def status(
    *,
    vehicle: str = DEFAULT_VEHICLE,
    connect: str = DEFAULT_CONNECT,
    timeout_s: float = 5.0,
    token: bytes | None = None,
) -> StatusReply:
    """The vehicle and daemon state."""
    common = {"vehicle": vehicle, "connect": connect, "timeout_s": timeout_s, "token": token}
    return await _typed("status", StatusReply, {}, common)


def takeoff_sync(alt_m: float, **kwargs: Any) -> Reply:
    """Blocking :func:`takeoff` (not from inside a running event loop)."""
    return asyncio.run(takeoff(alt_m, **kwargs))


def goto_sync(x_m: float, y_m: float, alt_m: float | None = None, **kwargs: Any) -> Reply:
    """Blocking :func:`goto`."""
    return asyncio.run(goto(x_m, y_m, alt_m, **kwargs))


def drop_sync(mass_kg: float, **kwargs: Any) -> DropReport:
    """Blocking :func:`drop`."""
    return asyncio.run(drop(mass_kg, **kwargs))


def identify_sync(**kwargs: Any) -> IdentifyReply:
    """Blocking :func:`identify`."""
    return asyncio.run(identify(**kwargs))


def land_sync(**kwargs: Any) -> Reply:
    """Blocking :func:`land`."""
    return asyncio.run(land(**kwargs))


def abort_sync(**kwargs: Any) -> Reply:
    """Blocking :func:`abort`."""
    return asyncio.run(abort(**kwargs))


def status_sync(**kwargs: Any) -> StatusReply:
    """Blocking :func:`status`."""
    return asyncio.run(status(**kwargs))
