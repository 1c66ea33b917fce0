"""Mission API server: zenoh queryables ``companion/<vehicle>/{takeoff,drop,goto,land,status}``.

The wire format is :mod:`companion.wire.mission`. Each query goes through, in order:

1. size limit (``oversized``) and JSON parsing (``malformed``),
   :func:`companion.wire.mission.decode_body`;
2. the optional ``authenticator`` (for the commands in ``authenticate``; by default all but
   ``status``), called with the decoded body, returning a refusal code or ``None``;
3. schema validation (``unsupported_version``, ``invalid_mass``, ``invalid_argument``,
   ``malformed``), :func:`companion.wire.mission.validate_request`, and a ``vehicle`` field, when
   present, naming this vehicle (``malformed`` otherwise);
4. the handler's coroutine (``takeoff(req)``, ``drop(req)``, ...), whose reply dict is
   checked against the reply model before it is sent.

A request refused in steps 1–3 never reaches the handler, so nothing moves. Every refusal is
logged with its command, code and request id, never with the body (which may carry a
signature). A handler that raises produces an ``internal`` reply.

Threading: zenoh calls the query callback on one of its threads. The callback only hands the
``Query`` object to the asyncio loop (``loop.call_soon_threadsafe``); the loop serves it in a
task of the server's task group and replies on the same ``Query`` when the handler's
coroutine finishes, then drops it (zenoh finalises a query, ending it on the querier's side,
when it is dropped — a kept ``Query`` can be answered long after the callback returned).
``goto`` is answered ``unsupported`` when the handler has no ``goto`` method.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections.abc import Callable, Collection, Mapping
from typing import Any, Protocol

import zenoh
from pydantic import BaseModel, ValidationError

from companion.tasks import AsyncResource, cancel_and_wait
from companion.wire.mission import (
    API_VERSION,
    MAX_REQUEST_BYTES,
    REPLY_MODELS,
    DropRequest,
    LandRequest,
    ReplyCode,
    Request,
    RequestRefusedError,
    StatusRequest,
    TakeoffRequest,
    decode_body,
    refuse,
    validate_request,
)

__all__ = ["Authenticator", "MissionApiServer", "MissionHandler", "mission_key"]

_log = logging.getLogger(__name__)

#: Commands served; ``goto`` is optional for the handler.
SERVED_COMMANDS: tuple[str, ...] = ("takeoff", "drop", "goto", "land", "abort", "status")

#: ``authenticator(body) -> refusal code or None`` (see companion.daemon.auth).
Authenticator = Callable[[dict[str, Any]], ReplyCode | None]

ReplyLike = Mapping[str, Any] | BaseModel


class MissionHandler(Protocol):
    """What the daemon implements. Each method returns when the command has finished.

    The returned dict (or pydantic model) holds at least ``accepted`` and ``code`` (see
    :mod:`companion.wire.mission`); ``v``, ``cmd`` and ``request_id`` are filled in by the server.
    A handler may also define ``async def goto(self, req: GotoRequest)`` and
    ``async def abort(self, req: AbortRequest)``.
    """

    async def takeoff(self, req: TakeoffRequest) -> ReplyLike: ...

    async def drop(self, req: DropRequest) -> ReplyLike: ...

    async def land(self, req: LandRequest) -> ReplyLike: ...

    async def status(self, req: StatusRequest) -> ReplyLike: ...


def mission_key(vehicle: str, cmd: str) -> str:
    """The zenoh key of a command: ``companion/<vehicle>/<cmd>``.

    >>> mission_key("drone1", "drop")
    'companion/drone1/drop'
    """
    if not vehicle or any(c in vehicle for c in "/*$?#"):
        raise ValueError(f"invalid vehicle name {vehicle!r}")
    return f"companion/{vehicle}/{cmd}"


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


class MissionApiServer(AsyncResource):
    """Async context manager serving the mission API on ``session`` for ``vehicle``.

    :param session: an open zenoh session (``companion.wire.session.open_session``).
    :param vehicle: vehicle name in the keys (no ``/`` or wildcards).
    :param handler: the daemon's command implementation (:class:`MissionHandler`).
    :param authenticator: request checker, ``None``: no authentication.
    :param authenticate: commands the authenticator is applied to.
    :param max_request_bytes: payload limit, bytes.
    :param max_pending: queries waiting for the loop beyond which ``busy`` is replied.
    """

    def __init__(
        self,
        *,
        session: zenoh.Session,
        vehicle: str,
        handler: MissionHandler,
        authenticator: Authenticator | None = None,
        authenticate: Collection[str] = ("takeoff", "drop", "goto", "land", "abort"),
        max_request_bytes: int = MAX_REQUEST_BYTES,
        max_pending: int = 32,
    ) -> None:
        self._session = session
        self._vehicle = vehicle
        self._keys = {cmd: mission_key(vehicle, cmd) for cmd in SERVED_COMMANDS}
        self._handler = handler
        self._authenticator = authenticator
        self._authenticate = frozenset(authenticate)
        self._max_request_bytes = max_request_bytes
        self._max_pending = max_pending
        self._loop: asyncio.AbstractEventLoop | None = None
        self._inbox: asyncio.Queue[tuple[str, zenoh.Query]] | None = None
        self._queryables: list[Any] = []
        self._task: asyncio.Task[None] | None = None
        #: Counters by reply code (observability and tests).
        self.replies_by_code: dict[str, int] = {}

    @property
    def keys(self) -> dict[str, str]:
        """Command → zenoh key served."""
        return dict(self._keys)

    async def __aenter__(self) -> MissionApiServer:
        self._loop = asyncio.get_running_loop()
        self._inbox = asyncio.Queue()
        self._task = asyncio.create_task(self._supervise(), name="mission_api")
        for cmd, key in self._keys.items():
            self._queryables.append(
                self._session.declare_queryable(key, self._callback(cmd), complete=True)
            )
        _log.info("mission API serving %s", ", ".join(self._keys.values()))
        return self

    async def aclose(self) -> None:
        for q in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()
        self._queryables.clear()
        task, self._task = self._task, None
        await cancel_and_wait(task)
        if self._inbox is not None:  # queries that arrived but were never started
            while not self._inbox.empty():
                cmd, query = self._inbox.get_nowait()
                self._send(cmd, query, refuse(ReplyCode.BUSY, "server shutting down", cmd=cmd))

    # -- zenoh threads -> loop -------------------------------------------------------------
    def _callback(self, cmd: str) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            loop = self._loop
            try:
                assert loop is not None
                loop.call_soon_threadsafe(self._enqueue, cmd, query)
            except (RuntimeError, AssertionError):  # loop closed: answer from this thread
                self._send(cmd, query, refuse(ReplyCode.BUSY, "server shutting down", cmd=cmd))

        return on_query

    def _enqueue(self, cmd: str, query: zenoh.Query) -> None:
        inbox = self._inbox
        if inbox is None or self._task is None or inbox.qsize() >= self._max_pending:
            self._log_refusal(cmd, ReplyCode.BUSY, "too many pending requests", None)
            self._send(cmd, query, refuse(ReplyCode.BUSY, "too many pending requests", cmd=cmd))
            return
        inbox.put_nowait((cmd, query))

    # -- loop side -------------------------------------------------------------------------
    async def _supervise(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._receive_loop(tg), name="mission_api.receive_loop")

    async def _receive_loop(self, tg: asyncio.TaskGroup) -> None:
        assert self._inbox is not None
        while True:
            cmd, query = await self._inbox.get()
            tg.create_task(self._serve(cmd, query), name=f"mission_api.{cmd}")

    async def _serve(self, cmd: str, query: zenoh.Query) -> None:
        try:
            reply = await self._handle(cmd, query)
        except asyncio.CancelledError:
            self._send(cmd, query, refuse(ReplyCode.ABORTED, "server shutting down", cmd=cmd))
            raise
        self._send(cmd, query, reply)

    async def _handle(self, cmd: str, query: zenoh.Query) -> dict[str, Any]:
        payload = query.payload
        raw = payload.to_bytes() if payload is not None else None
        request_id: str | None = None
        try:
            body = decode_body(raw, max_bytes=self._max_request_bytes)
            rid = body.get("request_id")
            request_id = rid if isinstance(rid, str) and len(rid) <= 64 else None
            if self._authenticator is not None and cmd in self._authenticate:
                try:
                    code = self._authenticator(body)
                except Exception:
                    _log.exception("mission %s: authenticator failed", cmd)
                    code = ReplyCode.INTERNAL
                if code is not None:
                    raise RequestRefusedError(code, "request not authenticated")
            request = validate_request(cmd, body)
            if request.vehicle is not None and request.vehicle != self._vehicle:
                raise RequestRefusedError(
                    ReplyCode.MALFORMED, f"request for vehicle {request.vehicle!r}"
                )
        except RequestRefusedError as exc:
            self._log_refusal(cmd, exc.code, str(exc), request_id)
            return refuse(exc.code, str(exc), cmd=cmd, request_id=request_id)
        return await self._call_handler(cmd, request, request_id)

    async def _call_handler(
        self, cmd: str, request: Request, request_id: str | None
    ) -> dict[str, Any]:
        method = getattr(self._handler, cmd, None)
        if method is None:
            self._log_refusal(cmd, ReplyCode.UNSUPPORTED, "not offered", request_id)
            return refuse(
                ReplyCode.UNSUPPORTED, f"{cmd} is not offered", cmd=cmd, request_id=request_id
            )
        try:
            result = await method(request)
            data = result.model_dump(mode="json") if isinstance(result, BaseModel) else dict(result)
            data.setdefault("v", API_VERSION)
            # a handler's refuse() leaves these None; the server knows them
            if data.get("cmd") is None:
                data["cmd"] = cmd
            if data.get("request_id") is None:
                data["request_id"] = request_id
            reply = REPLY_MODELS[cmd].model_validate(data).model_dump(mode="json")
        except asyncio.CancelledError:
            raise
        except (ValidationError, TypeError, ValueError) as exc:
            _log.error("mission %s: handler returned an invalid reply: %s", cmd, exc)
            return refuse(ReplyCode.INTERNAL, "invalid reply", cmd=cmd, request_id=request_id)
        except Exception:
            _log.exception("mission %s: handler failed", cmd)
            return refuse(ReplyCode.INTERNAL, "handler failed", cmd=cmd, request_id=request_id)
        if reply["accepted"]:
            _log.info(
                "mission %s accepted (%s, completed=%s) request_id=%s",
                cmd,
                reply["code"],
                reply["completed"],
                request_id,
            )
        else:
            self._log_refusal(cmd, reply["code"], reply.get("error"), request_id)
        return reply

    def _log_refusal(self, cmd: str, code: str, error: str | None, request_id: str | None) -> None:
        _log.warning("mission %s refused (%s): %s request_id=%s", cmd, code, error, request_id)

    def _send(self, cmd: str, query: zenoh.Query, reply: Mapping[str, Any]) -> None:
        code = str(reply.get("code"))
        self.replies_by_code[code] = self.replies_by_code.get(code, 0) + 1
        try:
            payload = json.dumps(_json_safe(dict(reply)), allow_nan=False)
            query.reply(self._keys[cmd], payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        except (zenoh.ZError, TypeError, ValueError) as exc:
            _log.error("mission %s: reply could not be sent: %s", cmd, exc)
        finally:
            with contextlib.suppress(zenoh.ZError):
                query.drop()  # type: ignore[no-untyped-call]  # zenoh stub
