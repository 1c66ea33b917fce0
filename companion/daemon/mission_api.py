"""Mission API server: zenoh queryables
``companion/<vehicle>/{takeoff,drop,goto,identify,land,status}``
(and ``debug_stall`` when the daemon enables it).

The wire format is :mod:`companion.wire.mission`. Each query goes through, in order:

1. admission, on the zenoh thread that delivers it: the rate limit of its key
   (``rate_limited``; never for ``land`` and ``abort``) and the bound on requests in flight
   (``busy``; ``land`` and ``abort`` have room of their own), both answered at once;
2. on the server's intake thread (never on the control loop's event loop): size limit
   (``oversized``) and JSON parsing (``malformed``, also for binary, nested or deep input),
   :func:`companion.wire.mission.decode_body`;
3. the ``authenticator`` (:class:`companion.daemon.auth.RequestAuthenticator`, every command
   when the daemon has a token): ``unauthenticated``, ``bad_token``, ``replayed``;
4. schema validation (``unsupported_version``, ``invalid_mass``, ``invalid_argument``,
   ``malformed``), :func:`companion.wire.mission.validate_request`, and a ``vehicle`` field, when
   present, naming this vehicle (``malformed`` otherwise);
5. on the event loop: the handler's coroutine (``takeoff(req)``, ``drop(req)``, ...), whose
   reply dict is checked against the reply model before it is sent.

A request refused in steps 1–4 never reaches the event loop, so a flood of bad requests costs
the control loop nothing but the interpreter's lock (the intake thread's work is bounded by
the rate limit), and nothing moves. Any input is answered: an unexpected exception in steps
2–5 becomes an ``internal`` reply. If the server's task dies anyway, :attr:`serving` ends
with the exception and the daemon hands control back and exits (``companion.daemon.service``).

Replies echo the request's ``request_id`` (when it fits the schema) and, with an
authenticator, carry a MAC bound to the request whenever its MAC verified
(:func:`companion.wire.signing.sign_reply`). Refusals are logged with command, code and
request id, control characters escaped (never the body, which may carry a signature); beyond
:data:`REFUSALS_LOGGED_PER_PERIOD` per :data:`REFUSAL_LOG_PERIOD_S` only counts are logged.
Without an authenticator a warning says so every ``unauthenticated_warning_period_s``.

Threading: zenoh finalises a query, ending it on the querier's side, when it is dropped, so a
``Query`` can be answered from any thread long after the callback returned; the server
replies from the zenoh thread (admission), the intake thread (refusals) or the loop
(handler replies), and drops it then.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final, Protocol

import zenoh
from pydantic import BaseModel, ValidationError

from companion.daemon.auth import RequestAuthenticator
from companion.daemon.rate_limit import KeyedRateLimit
from companion.tasks import AsyncResource, cancel_and_wait
from companion.wire.mission import (
    API_VERSION,
    MAX_REQUEST_BYTES,
    REPLY_MODELS,
    DebugStallRequest,
    DropRequest,
    LandRequest,
    ReplyCode,
    Request,
    RequestRefusedError,
    StatusRequest,
    TakeoffRequest,
    decode_body,
    refuse,
    request_id_of,
    validate_request,
)

__all__ = ["MissionApiServer", "MissionHandler", "mission_key", "printable"]

_log = logging.getLogger(__name__)

#: Commands served; ``goto``, ``identify`` and ``abort`` are optional for the handler.
SERVED_COMMANDS: tuple[str, ...] = (
    "takeoff",
    "drop",
    "goto",
    "identify",
    "land",
    "abort",
    "status",
)
#: Commands that end whatever runs: never rate limited, with in-flight room of their own.
PREEMPTING_COMMANDS: frozenset[str] = frozenset({"land", "abort"})
PREEMPTING_IN_FLIGHT: Final = 16
#: Refusals logged in full per period; the rest are counted and summarised.
REFUSALS_LOGGED_PER_PERIOD: Final = 10
REFUSAL_LOG_PERIOD_S: Final = 10.0
#: Longest text of one logged field, characters.
_LOG_FIELD_CHARS: Final = 200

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


def printable(value: object) -> str:
    """``value`` as one log-safe line: control characters, line breaks and non-ASCII escaped,
    at most 200 characters (a journal entry cannot be split or forged through it).

    >>> printable("ok\\nFAKE: injected")
    'ok\\\\nFAKE: injected'
    """
    text = str(value).encode("unicode_escape", "backslashreplace").decode("ascii")
    return text if len(text) <= _LOG_FIELD_CHARS else text[:_LOG_FIELD_CHARS] + "…"


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


@dataclass(frozen=True, slots=True)
class _Admitted:
    """A request that passed steps 2–4, on its way to the handler."""

    request: Request
    request_id: str | None
    request_mac: str | None


class _RefusalLog:
    """Refusal warnings, at most ``REFUSALS_LOGGED_PER_PERIOD`` per period, the rest counted
    (a flood must not flood the journal, nor cost a log line each). Thread-safe."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._period_end_s = 0.0
        self._logged = 0
        self._suppressed: Counter[str] = Counter()

    def refused(self, cmd: str, code: str, error: str | None, request_id: str | None) -> None:
        with self._lock:
            self._roll(self._clock())
            if self._logged >= REFUSALS_LOGGED_PER_PERIOD:
                self._suppressed[code] += 1
                return
            self._logged += 1
        _log.warning(
            "mission %s refused (%s): %s request_id=%s",
            cmd,
            printable(code),
            printable(error),
            printable(request_id),
        )

    def flush(self) -> None:
        with self._lock:
            self._roll(self._clock(), force=True)

    def _roll(self, now_s: float, *, force: bool = False) -> None:
        if now_s < self._period_end_s and not force:
            return
        if self._suppressed:
            counts = ", ".join(f"{c} {n}" for c, n in sorted(self._suppressed.items()))
            _log.warning(
                "mission API: %s more refusals not logged (%s)",
                sum(self._suppressed.values()),
                counts,
            )
            self._suppressed.clear()
        self._period_end_s = now_s + REFUSAL_LOG_PERIOD_S
        self._logged = 0


class MissionApiServer(AsyncResource):
    """Async context manager serving the mission API on ``session`` for ``vehicle``.

    :param session: an open zenoh session (``companion.wire.session.open_session``).
    :param vehicle: vehicle name in the keys (no ``/`` or wildcards).
    :param handler: the daemon's command implementation (:class:`MissionHandler`).
    :param authenticator: request checker for every command; ``None``: no authentication
        (then ``unauthenticated_warning_period_s``, if given, repeats a warning).
    :param max_request_bytes: payload limit, bytes.
    :param max_in_flight: requests admitted and not yet answered; beyond, ``busy``.
    :param rate_per_key_hz: sustained requests per second per command key;
        ``burst_per_key``: bucket size; beyond, ``rate_limited``.
    :param debug_stall: serve ``debug_stall`` (test hook), calling it on the loop with the
        stall duration, s; only with an ``authenticator`` (a hook that stops the control loop
        is never open to unsigned requests).
    """

    def __init__(
        self,
        *,
        session: zenoh.Session,
        vehicle: str,
        handler: MissionHandler,
        authenticator: RequestAuthenticator | None = None,
        max_request_bytes: int = MAX_REQUEST_BYTES,
        max_in_flight: int = 16,
        rate_per_key_hz: float = 20.0,
        burst_per_key: int = 20,
        debug_stall: Callable[[float], None] | None = None,
        unauthenticated_warning_period_s: float | None = None,
    ) -> None:
        self._session = session
        self._vehicle = vehicle
        if debug_stall is not None and authenticator is None:
            raise ValueError("debug_stall is served only with an authenticator")
        commands = SERVED_COMMANDS + (("debug_stall",) if debug_stall is not None else ())
        self._keys = {cmd: mission_key(vehicle, cmd) for cmd in commands}
        self._handler = handler
        self._authenticator = authenticator
        self._max_request_bytes = max_request_bytes
        self._max_in_flight = max_in_flight
        self._rate = KeyedRateLimit(rate_hz=rate_per_key_hz, burst=burst_per_key)
        self._debug_stall = debug_stall
        self._warn_period_s = unauthenticated_warning_period_s
        self._refusals = _RefusalLog()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._in_flight = 0
        self._open = False
        self._intake: queue.SimpleQueue[tuple[str, zenoh.Query] | None] = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._failed: asyncio.Future[None] | None = None
        self._queryables: list[Any] = []
        self._task: asyncio.Task[None] | None = None
        #: Counters by reply code (observability and tests).
        self.replies_by_code: dict[str, int] = {}

    @property
    def keys(self) -> dict[str, str]:
        """Command → zenoh key served."""
        return dict(self._keys)

    @property
    def serving(self) -> asyncio.Task[None]:
        """The server's task: runs while entered; ends with an exception only if the server
        failed (the daemon then stops)."""
        assert self._task is not None, "not entered"
        return self._task

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    async def __aenter__(self) -> MissionApiServer:
        self._loop = asyncio.get_running_loop()
        self._failed = self._loop.create_future()
        self._task = asyncio.create_task(self._supervise(), name="mission_api")
        self._worker = threading.Thread(target=self._intake_thread, name="mission_api", daemon=True)
        self._worker.start()
        self._open = True
        try:
            for cmd, key in self._keys.items():
                self._queryables.append(
                    self._session.declare_queryable(key, self._callback(cmd), complete=True)
                )
        except BaseException:
            await self.aclose()
            raise
        _log.info("mission API serving %s", ", ".join(self._keys.values()))
        if self._authenticator is None and self._warn_period_s is None:
            _log.warning("mission API unauthenticated: anyone who reaches it can fly the vehicle")
        return self

    async def aclose(self) -> None:
        self._open = False
        for q in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                q.undeclare()
        self._queryables.clear()
        worker, self._worker = self._worker, None
        if worker is not None:
            self._intake.put(None)
            await asyncio.to_thread(worker.join, 5.0)
        task, self._task = self._task, None
        try:
            await cancel_and_wait(task)
        except Exception as exc:  # the failure ended `serving`, which the owner watches
            _log.debug("mission API task had failed: %r", exc)
        finally:
            self._refusals.flush()
            while True:  # queries that arrived but were never started
                try:
                    item = self._intake.get_nowait()
                except queue.Empty:
                    break
                if item is not None:
                    cmd, query = item
                    self._finish(
                        cmd, query, refuse(ReplyCode.BUSY, "server shutting down", cmd=cmd)
                    )

    # -- zenoh threads: admission ----------------------------------------------------------
    def _callback(self, cmd: str) -> Callable[[zenoh.Query], None]:
        key = self._keys[cmd]

        # land and abort are never rate limited, and have in-flight room of their own: a flood
        # on their keys must not keep the operator's genuine request out. Every one of them is
        # checked on the intake thread (parsing and a MAC: tens of µs), so a flood there costs
        # CPU, not the abort; the network's access control is what keeps strangers out.
        preempting = cmd in PREEMPTING_COMMANDS
        limit = self._max_in_flight + (PREEMPTING_IN_FLIGHT if preempting else 0)

        def on_query(query: zenoh.Query) -> None:
            if not preempting and not self._rate.allow(key):
                self._answer_now(cmd, query, ReplyCode.RATE_LIMITED, "rate limit of this key")
                return
            with self._lock:
                admitted = self._open and self._in_flight < limit
                if admitted:
                    self._in_flight += 1
            if not admitted:
                why = "too many requests in flight" if self._open else "server shutting down"
                self._answer_now(cmd, query, ReplyCode.BUSY, why)
                return
            self._intake.put((cmd, query))

        return on_query

    def _answer_now(self, cmd: str, query: zenoh.Query, code: ReplyCode, why: str) -> None:
        self._refusals.refused(cmd, code, why, None)
        self._send(cmd, query, refuse(code, why, cmd=cmd), None)

    # -- intake thread: parse, authenticate, validate ------------------------------------
    def _intake_thread(self) -> None:
        try:
            while (item := self._intake.get()) is not None:
                cmd, query = item
                try:
                    outcome = self._admit(cmd, query)
                except Exception as exc:  # a bug: answer, keep serving
                    _log.exception("mission %s: request check failed", cmd)
                    outcome = (
                        refuse(ReplyCode.INTERNAL, f"check failed: {type(exc).__name__}", cmd=cmd),
                        None,
                    )
                if isinstance(outcome, _Admitted):
                    self._to_loop(cmd, query, outcome)
                else:
                    reply, mac = outcome
                    self._finish(cmd, query, reply, mac)
        except BaseException as exc:
            self._fail(exc)
            raise

    def _admit(self, cmd: str, query: zenoh.Query) -> _Admitted | tuple[dict[str, Any], str | None]:
        payload = query.payload
        request_id: str | None = None
        mac: str | None = None
        try:
            raw = payload.to_bytes() if payload is not None else None
            body = decode_body(raw, max_bytes=self._max_request_bytes)
            request_id = request_id_of(body)
            if self._authenticator is not None:
                result = self._authenticator.check(body)
                mac = result.request_mac
                if result.code is not None:
                    raise RequestRefusedError(result.code, f"not authenticated: {result.why}")
            request = validate_request(cmd, body)
            if request.vehicle is not None and request.vehicle != self._vehicle:
                raise RequestRefusedError(
                    ReplyCode.MALFORMED, f"request for vehicle {request.vehicle!r}"
                )
        except RequestRefusedError as exc:
            self._refusals.refused(cmd, exc.code, str(exc), request_id)
            return refuse(exc.code, str(exc), cmd=cmd, request_id=request_id), mac
        return _Admitted(request, request_id, mac)

    def _to_loop(self, cmd: str, query: zenoh.Query, admitted: _Admitted) -> None:
        loop = self._loop
        try:
            assert loop is not None
            loop.call_soon_threadsafe(self._start, cmd, query, admitted)
        except (RuntimeError, AssertionError):  # loop closed
            reply = refuse(
                ReplyCode.BUSY, "server shutting down", cmd=cmd, request_id=admitted.request_id
            )
            self._finish(cmd, query, reply, admitted.request_mac)

    def _fail(self, exc: BaseException) -> None:
        """From the intake thread: end :attr:`serving` with ``exc`` (the daemon stops)."""
        loop, failed = self._loop, self._failed

        def set_failed() -> None:
            if failed is not None and not failed.done():  # never a BaseException on the loop
                error = RuntimeError(f"mission API intake thread died: {exc!r}")
                error.__cause__ = exc
                failed.set_exception(error)

        if loop is not None and self._open:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(set_failed)

    # -- loop side -------------------------------------------------------------------------
    async def _supervise(self) -> None:
        assert self._failed is not None
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            if self._authenticator is None and self._warn_period_s is not None:
                tg.create_task(self._warn_unauthenticated(self._warn_period_s))
            tg.create_task(self._flush_refusals(), name="mission_api.refusal_log")
            try:
                await self._failed  # set only by a dead intake thread
            finally:
                self._tg = None

    async def _warn_unauthenticated(self, period_s: float) -> None:
        while True:
            _log.warning(
                "mission API unauthenticated (auth.required = false): anyone who reaches "
                "%s can fly the vehicle",
                mission_key(self._vehicle, "*"),
            )
            await asyncio.sleep(period_s)

    async def _flush_refusals(self) -> None:
        while True:
            await asyncio.sleep(REFUSAL_LOG_PERIOD_S)
            self._refusals.flush()

    def _start(self, cmd: str, query: zenoh.Query, admitted: _Admitted) -> None:
        tg = self._tg
        try:
            if tg is None:
                raise RuntimeError("not serving")
            tg.create_task(self._serve(cmd, query, admitted), name=f"mission_api.{cmd}")
        except RuntimeError:
            reply = refuse(
                ReplyCode.BUSY, "server shutting down", cmd=cmd, request_id=admitted.request_id
            )
            self._finish(cmd, query, reply, admitted.request_mac)

    async def _serve(self, cmd: str, query: zenoh.Query, admitted: _Admitted) -> None:
        rid, mac = admitted.request_id, admitted.request_mac
        try:
            reply = await self._call_handler(cmd, admitted.request, rid)
        except asyncio.CancelledError:
            reply = refuse(ReplyCode.ABORTED, "server shutting down", cmd=cmd, request_id=rid)
            self._finish(cmd, query, reply, mac)
            raise
        except Exception:  # _call_handler answers errors itself; this is a last resort
            _log.exception("mission %s: serving failed", cmd)
            reply = refuse(ReplyCode.INTERNAL, "serving failed", cmd=cmd, request_id=rid)
        self._finish(cmd, query, reply, mac)

    async def _call_handler(
        self, cmd: str, request: Request, request_id: str | None
    ) -> dict[str, Any]:
        if isinstance(request, DebugStallRequest):
            assert self._debug_stall is not None
            self._debug_stall(request.duration_s)
            _log.warning("mission debug_stall: control loop stalled for %.2f s", request.duration_s)
            return _accepted(cmd, request_id, duration_s=request.duration_s)
        method = getattr(self._handler, cmd, None)
        if method is None:
            self._refusals.refused(cmd, ReplyCode.UNSUPPORTED, "not offered", request_id)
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
            data["request_id"] = request_id
            reply = REPLY_MODELS[cmd].model_validate(data).model_dump(mode="json")
        except asyncio.CancelledError:
            raise
        except (ValidationError, TypeError, ValueError) as exc:
            _log.error("mission %s: handler returned an invalid reply: %s", cmd, printable(exc))
            return refuse(ReplyCode.INTERNAL, "invalid reply", cmd=cmd, request_id=request_id)
        except Exception:
            _log.exception("mission %s: handler failed", cmd)
            return refuse(ReplyCode.INTERNAL, "handler failed", cmd=cmd, request_id=request_id)
        if reply["accepted"]:
            _log.info(
                "mission %s accepted (%s, completed=%s) request_id=%s",
                cmd,
                printable(reply["code"]),
                reply["completed"],
                printable(request_id),
            )
        else:
            self._refusals.refused(cmd, reply["code"], reply.get("error"), request_id)
        return reply

    # -- replies (any thread) ----------------------------------------------------------------
    def _finish(
        self, cmd: str, query: zenoh.Query, reply: Mapping[str, Any], mac: str | None = None
    ) -> None:
        """Send the reply of an admitted request and free its in-flight slot."""
        try:
            self._send(cmd, query, reply, mac)
        finally:
            with self._lock:
                self._in_flight = max(0, self._in_flight - 1)

    def _send(
        self, cmd: str, query: zenoh.Query, reply: Mapping[str, Any], mac: str | None
    ) -> None:
        code = str(reply.get("code"))
        with self._lock:
            self.replies_by_code[code] = self.replies_by_code.get(code, 0) + 1
        try:
            data = _json_safe(dict(reply))
            if self._authenticator is not None and mac is not None:
                data = self._authenticator.sign_reply(data, mac)
            payload = json.dumps(data, allow_nan=False)
            query.reply(self._keys[cmd], payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        except (zenoh.ZError, TypeError, ValueError) as exc:
            _log.error("mission %s: reply could not be sent: %s", cmd, printable(exc))
        finally:
            with contextlib.suppress(zenoh.ZError):
                query.drop()  # type: ignore[no-untyped-call]  # zenoh stub


def _accepted(cmd: str, request_id: str | None, **fields: Any) -> dict[str, Any]:
    """The reply of a command the server completes itself (``debug_stall``)."""
    return {
        "v": API_VERSION,
        "cmd": cmd,
        "accepted": True,
        "completed": True,
        "code": str(ReplyCode.OK),
        "error": None,
        "request_id": request_id,
        **fields,
    }
