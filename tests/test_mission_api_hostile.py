"""The mission API against hostile input and floods (real zenoh on 127.0.0.1, in process):
every input answered and the server still serving, rate limit and in-flight bound, replies
bound to their request, log-safe request ids, authenticated ``status`` and ``debug_stall``,
the unauthenticated warning."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections.abc import AsyncIterator
from typing import Any

import pytest
import zenoh
from api_attacker import INJECTED_LINE, hostile_payloads
from test_mission_api import FakeHandler, free_port, raw_query

import mission
from companion.daemon.auth import RequestAuthenticator
from companion.daemon.mission_api import MissionApiServer
from companion.wire.mission import ReplyCode, decode_body
from companion.wire.session import open_session
from companion.wire.signing import sign_reply, sign_request

TOKEN = b"0123456789abcdef0123456789abcdef"


async def _server(**kwargs: Any) -> AsyncIterator[tuple[str, MissionApiServer, FakeHandler]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    handler = kwargs.pop("handler", None) or FakeHandler()
    try:
        server = MissionApiServer(session=session, vehicle="drone1", handler=handler, **kwargs)
        async with server:
            yield endpoint, server, handler
    finally:
        session.close()


@pytest.mark.parametrize("cmd", ["status", "land", "drop"])
async def test_every_hostile_input_is_refused_and_the_server_keeps_serving(cmd: str) -> None:
    """Nested (the RecursionError case), oversized, binary, mistyped, unknown-key and forged
    requests each get a refusal; none reaches the handler; status still answers; the serving
    task is alive."""
    auth = RequestAuthenticator(TOKEN, vehicle="drone1")
    async for endpoint, server, handler in _server(authenticator=auth):
        key = f"companion/drone1/{cmd}"
        refusals = {"malformed", "oversized", "unauthenticated", "bad_token"}
        for case, payload in hostile_payloads(cmd).items():
            reply = await asyncio.to_thread(raw_query, endpoint, key, payload)
            assert not reply["accepted"], (case, reply)
            assert reply["code"] in refusals, (case, reply)
            want = "malformed" if case.startswith(("nested", "deep", "binary")) else None
            assert want is None or reply["code"] == want, (case, reply)
        assert handler.calls == []
        assert not server.serving.done()
        assert (await mission.status(connect=endpoint, timeout_s=5, token=TOKEN)).ok


def test_decode_body_nested_is_malformed_not_recursion_error() -> None:
    """The finding's request: a ≤ 4 KB nested array raised RecursionError out of
    decode_body; now it is a malformed refusal."""
    from companion.wire.mission import RequestRefusedError

    for payload in (b"[" * 2000 + b"]" * 2000, b'{"a":' * 600 + b"1" + b"}" * 600):
        with pytest.raises(RequestRefusedError) as info:
            decode_body(payload)
        assert info.value.code == ReplyCode.MALFORMED


async def test_rate_limit_per_key() -> None:
    """Beyond the burst, requests on a key are answered rate_limited at once; another key
    keeps its own budget."""
    async for endpoint, _srv, _ in _server(rate_per_key_hz=1.0, burst_per_key=3):
        key = "companion/drone1/drop"
        codes = [
            (await asyncio.to_thread(raw_query, endpoint, key, b"x"))["code"] for _ in range(5)
        ]
        assert codes == ["malformed"] * 3 + ["rate_limited"] * 2
        assert (await mission.status(connect=endpoint)).ok


async def test_genuine_request_gets_through_a_flood_on_its_key() -> None:
    """While another process-like sender floods the status key far beyond its rate limit,
    a genuine signed status still gets its answer (the client retries door refusals)."""
    auth = RequestAuthenticator(TOKEN, vehicle="drone1")
    async for endpoint, server, _ in _server(authenticator=auth, rate_per_key_hz=10.0,
                                             burst_per_key=5):  # fmt: skip
        stop = threading.Event()

        def flood(endpoint: str = endpoint, stop: threading.Event = stop) -> None:
            s = open_session(connect=[endpoint], mode="client")
            try:
                while not stop.is_set():
                    s.get("companion/drone1/status", lambda r: None, payload=b"x", timeout=1)
                    stop.wait(0.005)
            finally:
                s.close()

        sender = threading.Thread(target=flood)
        sender.start()
        try:
            await asyncio.sleep(0.5)
            st = await mission.status(connect=endpoint, token=TOKEN, timeout_s=10)
        finally:
            stop.set()
            sender.join()
        assert st.ok, st
        assert server.replies_by_code["rate_limited"] > 20


async def test_land_is_never_rate_limited_by_a_flood_on_its_key() -> None:
    """A bad-token flood on the land key far beyond the per-key rate: no land request is
    answered rate_limited, and the operator's signed land gets through at once (on the
    drop key the same flood is rate limited)."""
    auth = RequestAuthenticator(TOKEN, vehicle="drone1")
    async for endpoint, server, _ in _server(authenticator=auth, rate_per_key_hz=5.0,
                                             burst_per_key=2):  # fmt: skip
        key = "companion/drone1/land"
        codes = [
            (await asyncio.to_thread(raw_query, endpoint, key, b'{"v": 1, "cmd": "land"}'))[
                "code"
            ]
            for _ in range(20)
        ]
        assert "rate_limited" not in codes, codes
        assert set(codes) == {"unauthenticated"}, codes
        drop_codes = [
            (await asyncio.to_thread(raw_query, endpoint, "companion/drone1/drop", b"x"))["code"]
            for _ in range(6)
        ]
        assert "rate_limited" in drop_codes, drop_codes
        landed = await mission.land(connect=endpoint, token=TOKEN, timeout_s=5)
        assert landed.ok, landed
        assert server.replies_by_code.get("rate_limited", 0) == drop_codes.count("rate_limited")


async def test_in_flight_bound() -> None:
    """With max_in_flight requests running (slow drops), the next one is refused busy at
    the door (the client retries it until its timeout); a slot frees when a request
    completes."""
    handler = FakeHandler(drop_delay_s=1.5)
    async for endpoint, server, _ in _server(handler=handler, max_in_flight=2):
        t1 = asyncio.create_task(mission.drop(0.095, connect=endpoint))
        await asyncio.sleep(0.3)
        t2 = asyncio.create_task(mission.status(connect=endpoint))  # fast: frees its slot
        assert (await t2).ok
        t3 = asyncio.create_task(mission.drop(0.05, connect=endpoint))
        await asyncio.sleep(0.3)
        assert server.in_flight == 2
        busy = await mission.status(connect=endpoint, timeout_s=0.4)  # retried, still full
        assert (busy.accepted, busy.code) == (False, ReplyCode.BUSY)
        later = await mission.status(connect=endpoint, timeout_s=5)  # retried until a slot frees
        assert later.ok
        assert t1.done()
        assert (await t1).ok
        assert (await t3).ok
        assert (await mission.status(connect=endpoint)).ok
        assert server.in_flight == 0


async def test_replies_echo_request_id_and_carry_a_mac() -> None:
    """With a token every reply to a verified request carries a MAC bound to it, refusals
    after verification included; request ids are echoed."""
    auth = RequestAuthenticator(TOKEN, vehicle="drone1")
    async for endpoint, _, _ in _server(authenticator=auth):
        body = sign_request(
            {"v": 1, "cmd": "drop", "mass_kg": -1.0, "request_id": "r-1"}, TOKEN, vehicle="drone1"
        )
        reply = await asyncio.to_thread(
            raw_query, endpoint, "companion/drone1/drop", json.dumps(body).encode()
        )
        assert (reply["code"], reply["request_id"]) == ("invalid_mass", "r-1")
        expected = sign_reply(reply, TOKEN, body["auth"]["mac"])
        assert reply["auth"] == expected["auth"]
        ok = await mission.status(connect=endpoint, token=TOKEN)
        assert ok.ok


class _Impostor:
    """A queryable on a key that answers with whatever ``make(body)`` returns."""

    def __init__(self, session: zenoh.Session, key: str, make: Any) -> None:
        def on_query(query: zenoh.Query) -> None:
            body = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            query.reply(query.key_expr, json.dumps(make(body)))

        self.q = session.declare_queryable(key, on_query)


async def test_client_rejects_replies_not_bound_to_its_request() -> None:
    """The client ignores a reply with another request_id; with a token it refuses an
    acceptance without a valid MAC (unverified_reply), and returns an unsigned pre-auth
    refusal as a refusal."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    ok = {"v": 1, "accepted": True, "completed": True, "code": "ok", "error": None}
    try:
        imp = _Impostor(session, "companion/drone1/land", lambda b: {**ok, "request_id": "other"})
        with pytest.raises(mission.MissionError) as info:
            await mission.land(connect=endpoint, timeout_s=3)
        assert info.value.code == ReplyCode.UNVERIFIED_REPLY
        imp.q.undeclare()
        imp = _Impostor(
            session, "companion/drone1/land", lambda b: {**ok, "request_id": b["request_id"]}
        )
        assert (await mission.land(connect=endpoint, timeout_s=3)).ok  # no token: id suffices
        with pytest.raises(mission.MissionError) as info:
            await mission.land(connect=endpoint, timeout_s=3, token=TOKEN)
        assert info.value.code == ReplyCode.UNVERIFIED_REPLY
        imp.q.undeclare()

        def wrong_mac(b: dict[str, Any]) -> dict[str, Any]:
            r = {**ok, "request_id": b["request_id"]}
            return sign_reply(r, TOKEN, "0" * 64)  # a MAC for another request

        imp = _Impostor(session, "companion/drone1/land", wrong_mac)
        with pytest.raises(mission.MissionError) as info:
            await mission.land(connect=endpoint, timeout_s=3, token=TOKEN)
        assert info.value.code == ReplyCode.UNVERIFIED_REPLY
        imp.q.undeclare()

        def right_mac(b: dict[str, Any]) -> dict[str, Any]:
            return sign_reply({**ok, "request_id": b["request_id"]}, TOKEN, b["auth"]["mac"])

        imp = _Impostor(session, "companion/drone1/land", right_mac)
        assert (await mission.land(connect=endpoint, timeout_s=3, token=TOKEN)).ok
        imp.q.undeclare()
        refusal = {**ok, "accepted": False, "completed": False, "code": "bad_token"}
        imp = _Impostor(
            session, "companion/drone1/land", lambda b: {**refusal, "request_id": b["request_id"]}
        )
        r = await mission.land(connect=endpoint, timeout_s=3, token=TOKEN)
        assert (r.accepted, r.code) == (False, ReplyCode.BAD_TOKEN)
        imp.q.undeclare()
    finally:
        session.close()


async def test_request_id_never_logged_raw(caplog: pytest.LogCaptureFixture) -> None:
    """A request_id with a newline and escape codes is refused (schema), not echoed, and the
    log line escapes it: no record contains a line break or starts a forged line."""
    caplog.set_level(logging.INFO)
    async for endpoint, _, handler in _server():
        rid = f"x\n{INJECTED_LINE}\r\x1b[2J"
        for cmd, extra in (("status", {}), ("drop", {"mass_kg": 0.095}), ("land", {})):
            body = {"v": 1, "cmd": cmd, "request_id": rid, **extra}
            reply = await asyncio.to_thread(
                raw_query, endpoint, f"companion/drone1/{cmd}", json.dumps(body).encode()
            )
            assert (reply["code"], reply["request_id"]) == ("malformed", None)
        body = {"v": 1, "cmd": "land", "request_id": "ok", "x\n" + INJECTED_LINE: 1}
        reply = await asyncio.to_thread(
            raw_query, endpoint, "companion/drone1/land", json.dumps(body).encode()
        )
        assert reply["code"] == "malformed"
        assert handler.calls == []
    messages = [r.getMessage() for r in caplog.records]
    assert any("refused" in m for m in messages)
    for m in messages:
        assert "\n" not in m, m
        assert "\r" not in m, m
        assert "\x1b" not in m, m


async def test_status_and_debug_stall_need_the_token() -> None:
    """With a token, status and debug_stall are refused unsigned; debug_stall is served only
    when enabled and with a token, and signed it calls the stall hook."""
    stalls: list[float] = []
    auth = RequestAuthenticator(TOKEN, vehicle="drone1")
    async for endpoint, server, _ in _server(authenticator=auth, debug_stall=stalls.append):
        assert "debug_stall" in server.keys
        body = {"v": 1, "cmd": "debug_stall", "duration_s": 1.5}
        key = "companion/drone1/debug_stall"
        r = await asyncio.to_thread(raw_query, endpoint, key, json.dumps(body).encode())
        assert r["code"] == "unauthenticated"
        assert stalls == []
        signed = sign_request(body, TOKEN, vehicle="drone1")
        r = await asyncio.to_thread(raw_query, endpoint, key, json.dumps(signed).encode())
        assert r["accepted"], r
        assert stalls == [1.5]
        st = await mission.status(connect=endpoint)
        assert st.code == ReplyCode.UNAUTHENTICATED
    async for _, server, _ in _server(authenticator=auth):
        assert "debug_stall" not in server.keys
    with pytest.raises(ValueError, match="authenticator"):  # never served unsigned
        MissionApiServer(session=None, vehicle="drone1", handler=FakeHandler(),  # type: ignore[arg-type]
                         debug_stall=stalls.append)  # fmt: skip


async def test_unauthenticated_warning_repeats(caplog: pytest.LogCaptureFixture) -> None:
    """Without an authenticator the server warns every period."""
    caplog.set_level(logging.WARNING)
    async for _ in _server(unauthenticated_warning_period_s=0.2):
        await asyncio.sleep(0.7)
    warnings = [r for r in caplog.records if "unauthenticated (auth.required = false)" in r.msg]
    assert len(warnings) >= 3


async def test_refusal_flood_logs_are_throttled(caplog: pytest.LogCaptureFixture) -> None:
    """60 refusals log at most 10 lines in full, the rest as a count."""
    caplog.set_level(logging.WARNING)
    async for endpoint, server, _ in _server(rate_per_key_hz=1000.0, burst_per_key=1000):
        s = open_session(connect=[endpoint], mode="client")
        try:
            for _ in range(60):
                list(s.get("companion/drone1/drop", payload=b"x", timeout=2.0))
        finally:
            s.close()
        assert server.replies_by_code["malformed"] == 60
    full = [r for r in caplog.records if "refused (malformed)" in r.getMessage()]
    summary = [r for r in caplog.records if "more refusals not logged" in r.getMessage()]
    assert len(full) == 10
    assert summary
    assert "malformed 50" in summary[-1].getMessage()


async def test_intake_thread_death_ends_serving() -> None:
    """If the intake thread dies (an exception no check catches), ``serving`` ends with an
    error, which the daemon treats as fatal."""
    async for endpoint, server, _ in _server():
        original = server._admit

        def dying(cmd: str, query: zenoh.Query, original: Any = original) -> Any:
            if cmd == "land":
                raise KeyboardInterrupt("injected")
            return original(cmd, query)

        server._admit = dying  # type: ignore[method-assign]
        threading.excepthook = lambda args: None  # the thread's death is expected here
        s = open_session(connect=[endpoint], mode="client")
        try:
            list(s.get("companion/drone1/land", payload=b"{}", timeout=1.0))
        finally:
            s.close()
        with pytest.raises(ExceptionGroup) as info:
            await asyncio.wait_for(asyncio.shield(server.serving), 5.0)
        threading.excepthook = threading.__excepthook__
        assert info.group_contains(RuntimeError, match="intake thread died")
