"""Mission API client: ``takeoff``, ``goto``, ``drop``, ``land``, ``status`` (async + sync twins).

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
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import time
import uuid
from pathlib import Path
from typing import Any, TypeVar

import zenoh
from pydantic import ValidationError

from companion.errors import CompanionError
from companion.wire.mission import (
    API_VERSION,
    DobSetting,
    DropReport,
    Reply,
    ReplyCode,
    StatusReply,
)
from companion.wire.session import open_session

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_TIMEOUT_S",
    "DEFAULT_VEHICLE",
    "MissionError",
    "MissionTimeoutError",
    "MissionUnreachableError",
    "abort",
    "abort_sync",
    "drop",
    "drop_sync",
    "goto",
    "goto_sync",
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


def _query_blocking(key: str, payload: bytes, connect: str, timeout_s: float) -> dict[str, Any]:
    try:
        session = open_session(connect=[connect], mode="client")
    except zenoh.ZError as exc:
        raise MissionUnreachableError(
            ReplyCode.UNREACHABLE, f"no daemon at {connect}: {exc}"
        ) from exc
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
            except ValueError as exc:
                raise MissionError(ReplyCode.MALFORMED, f"reply is not JSON: {exc}") from exc
            if not isinstance(data, dict):
                raise MissionError(ReplyCode.MALFORMED, "reply is not a JSON object")
            return data
        elapsed_s = time.monotonic() - t0_s
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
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

    :param cmd: ``takeoff``, ``drop``, ``goto``, ``land``, ``abort`` or ``status``.
    :param args: command fields (``{"mass_kg": 0.095}``), sent unchanged.
    :param timeout_s: reply timeout, s, > 0.
    :raises MissionTimeoutError: no reply in ``timeout_s``.
    :raises MissionUnreachableError: no daemon or no queryable.
    """
    if not timeout_s > 0:
        raise ValueError(f"timeout_s must be > 0 s, got {timeout_s}")
    body: dict[str, Any] = {
        "v": API_VERSION,
        "cmd": cmd,
        "vehicle": vehicle,
        **_json_compatible(args),
        "request_id": uuid.uuid4().hex,
    }
    if token is not None:
        body = _sign(body, token, vehicle)
    payload = json.dumps(body).encode()
    key = f"companion/{vehicle}/{cmd}"
    return await asyncio.to_thread(_query_blocking, key, payload, connect, timeout_s)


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


def land_sync(**kwargs: Any) -> Reply:
    """Blocking :func:`land`."""
    return asyncio.run(land(**kwargs))


def abort_sync(**kwargs: Any) -> Reply:
    """Blocking :func:`abort`."""
    return asyncio.run(abort(**kwargs))


def status_sync(**kwargs: Any) -> StatusReply:
    """Blocking :func:`status`."""
    return asyncio.run(status(**kwargs))
