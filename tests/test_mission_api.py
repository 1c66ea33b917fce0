"""Mission API over real zenoh sessions on 127.0.0.1: server, client, refusals, timeouts."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import sys
import types
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

import mission
from companion.daemon.mission_api import MissionApiServer
from companion.wire.mission import DropRequest, ReplyCode, StatusRequest, TakeoffRequest
from companion.wire.session import open_session


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class FakeHandler:
    """Vehicle stand-in: records calls, refuses a second drop, keeps a payload flag."""

    capacity_kg: float = 0.2
    drop_delay_s: float = 0.0
    released: bool = False
    calls: list[tuple[str, Any]] = field(default_factory=list)
    fail_with: Exception | None = None

    async def takeoff(self, req: TakeoffRequest) -> dict[str, Any]:
        self.calls.append(("takeoff", req))
        return {"accepted": True, "code": "ok", "alt_m": req.alt_m}

    async def drop(self, req: DropRequest) -> dict[str, Any]:
        self.calls.append(("drop", req))
        if self.fail_with is not None:
            raise self.fail_with
        if req.mass_kg > self.capacity_kg:
            return {"accepted": False, "code": "mass_over_capacity", "error": "too heavy"}
        if self.released:
            return {"accepted": False, "code": "already_released", "error": "no payload"}
        await asyncio.sleep(self.drop_delay_s)
        self.released = True
        return {
            "accepted": True,
            "code": "ok",
            "mass_kg": req.mass_kg,
            "dob": req.dob,
            "method": req.method or "paper",
            "l2_m": 0.5,
            "max_dev_m": 0.05,
            "ss_err_m": 0.001,
            "log": "/var/log/companion/flight.mcap",
        }

    async def land(self, req: Any) -> dict[str, Any]:
        self.calls.append(("land", req))
        return {"accepted": True, "code": "ok"}

    async def status(self, req: StatusRequest) -> dict[str, Any]:
        self.calls.append(("status", req))
        return {"accepted": True, "code": "ok", "armed": True, "payload_released": self.released}


@dataclass
class Daemon:
    """A running server: its endpoint, handler and server object."""

    connect: str
    handler: FakeHandler
    server: MissionApiServer
    session: zenoh.Session


async def _serve(
    handler: FakeHandler, authenticator: Callable[[dict[str, Any]], str | None] | None = None
) -> AsyncIterator[Daemon]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    try:
        server = MissionApiServer(
            session=session, vehicle="drone1", handler=handler, authenticator=authenticator
        )
        async with server:
            yield Daemon(endpoint, handler, server, session)
    finally:
        session.close()


@pytest.fixture
async def daemon() -> AsyncIterator[Daemon]:
    """A mission API server with a fake handler on a free loopback port."""
    async for d in _serve(FakeHandler()):
        yield d


def raw_query(connect: str, key: str, payload: bytes, timeout_s: float = 5.0) -> dict[str, Any]:
    """Send an arbitrary payload (bypassing the client) and return the decoded reply."""
    session = open_session(connect=[connect], mode="client")
    try:
        for reply in session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                data = json.loads(reply.ok.payload.to_bytes())
                assert isinstance(data, dict)
                return data
    finally:
        session.close()
    raise AssertionError("no reply")


async def test_mission_api_drop_accepted(daemon: Daemon) -> None:
    """A valid drop reaches the handler and returns a DropReport with the metrics."""
    report = await mission.drop(0.095, dob="standard", connect=daemon.connect, timeout_s=10)
    assert report.ok
    assert report.code == ReplyCode.OK
    assert (report.mass_kg, report.dob, report.method) == (0.095, "standard", "paper")
    assert (report.l2_m, report.max_dev_m, report.ss_err_m) == (0.5, 0.05, 0.001)
    assert report.log == "/var/log/companion/flight.mcap"
    assert report.request_id
    assert report.cmd == "drop"
    assert report.v == 1
    ((name, req),) = daemon.handler.calls
    assert name == "drop"
    assert isinstance(req, DropRequest)
    assert req.mass_kg == 0.095


async def test_mission_api_takeoff_land_status(daemon: Daemon) -> None:
    """takeoff, status and land round-trip with their reply models."""
    r = await mission.takeoff(1.5, connect=daemon.connect)
    assert r.ok
    assert r.model_extra == {"alt_m": 1.5}
    s = await mission.status(connect=daemon.connect)
    assert s.ok
    assert s.armed is True
    assert s.payload_released is False
    assert (await mission.land(connect=daemon.connect)).ok
    assert [c[0] for c in daemon.handler.calls] == ["takeoff", "status", "land"]


@pytest.mark.parametrize(
    ("mass", "code"),
    [
        ("0.095", ReplyCode.INVALID_MASS),
        (math.nan, ReplyCode.INVALID_MASS),
        (math.inf, ReplyCode.INVALID_MASS),
        (-0.1, ReplyCode.INVALID_MASS),
        (0.0, ReplyCode.INVALID_MASS),
        (None, ReplyCode.INVALID_MASS),
        (True, ReplyCode.INVALID_MASS),
    ],
)
async def test_mission_api_drop_bad_mass_refused(daemon: Daemon, mass: Any, code: str) -> None:
    """Bad masses are refused by the server's schema check with the right code, before the
    handler, and the payload stays attached. (The capacity check is the daemon's, not the
    server's: tests/test_daemon_security.py asks a real daemon for 5 kg.)"""
    report = await mission.drop(mass, connect=daemon.connect, timeout_s=10)
    assert not report.accepted
    assert not report.completed
    assert report.code == code
    assert report.error
    assert daemon.handler.released is False
    status = await mission.status(connect=daemon.connect)
    assert status.payload_released is False
    # server-side refusals never reach the handler
    assert [c for c in daemon.handler.calls if c[0] == "drop"] == []


async def test_mission_api_second_drop_refused(daemon: Daemon) -> None:
    """A second drop is refused by the handler (already_released)."""
    assert (await mission.drop(0.095, connect=daemon.connect)).ok
    again = await mission.drop(0.095, connect=daemon.connect)
    assert (again.accepted, again.code) == (False, ReplyCode.ALREADY_RELEASED)


async def test_mission_api_bad_argument_refused(daemon: Daemon) -> None:
    """An unknown dob setting and an out-of-range altitude are invalid_argument."""
    # "magic" is not a DobSetting on purpose: the daemon must refuse what the client sends
    r = await mission.drop(0.095, dob="magic", connect=daemon.connect)  # type: ignore[arg-type]
    assert r.code == ReplyCode.INVALID_ARGUMENT
    r2 = await mission.takeoff(-1.0, connect=daemon.connect)
    assert r2.code == ReplyCode.INVALID_ARGUMENT
    assert daemon.handler.calls == []


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (b"not json", ReplyCode.MALFORMED),
        (b"[1, 2]", ReplyCode.MALFORMED),
        (b"\xff\xfe", ReplyCode.MALFORMED),
        (b"", ReplyCode.MALFORMED),
        (b'{"v": 1, "cmd": "drop", "mass_kg": 0.1, "extra": 1}', ReplyCode.MALFORMED),
        (b'{"v": 1, "cmd": "land", "mass_kg": 0.1}', ReplyCode.MALFORMED),
        (b'{"v": 2, "cmd": "drop", "mass_kg": 0.1}', ReplyCode.UNSUPPORTED_VERSION),
        (b'{"cmd": "drop", "mass_kg": 0.1}', ReplyCode.UNSUPPORTED_VERSION),
        (
            b'{"v": 1, "cmd": "drop", "mass_kg": 0.1, "pad": "' + b"x" * 5000 + b'"}',
            ReplyCode.OVERSIZED,
        ),
    ],
)
async def test_mission_api_malformed_refused(daemon: Daemon, payload: bytes, code: str) -> None:
    """Malformed, oversized and wrong-version payloads are refused before the handler."""
    reply = await asyncio.to_thread(raw_query, daemon.connect, "companion/drone1/drop", payload)
    assert (reply["accepted"], reply["completed"], reply["code"]) == (False, False, code)
    assert daemon.handler.calls == []
    assert daemon.server.replies_by_code[code] == 1


async def test_mission_api_handler_error_is_internal() -> None:
    """A handler that raises produces an internal refusal and the server keeps serving."""
    handler = FakeHandler(fail_with=RuntimeError("boom"))
    async for d in _serve(handler):
        r = await mission.drop(0.095, connect=d.connect)
        assert (r.accepted, r.code) == (False, ReplyCode.INTERNAL)
        assert (await mission.status(connect=d.connect)).ok


async def test_mission_api_invalid_handler_reply_is_internal() -> None:
    """A handler reply without accepted/code is replaced by an internal refusal."""

    class Broken(FakeHandler):
        async def status(self, req: StatusRequest) -> dict[str, Any]:
            return {"armed": True}

    async for d in _serve(Broken()):
        r = await mission.status(connect=d.connect)
        assert (r.accepted, r.code) == (False, ReplyCode.INTERNAL)


async def test_mission_api_goto_unsupported(daemon: Daemon) -> None:
    """goto is answered unsupported when the handler has no goto method."""
    r = await mission.goto(1.0, 0.5, connect=daemon.connect)
    assert (r.accepted, r.code) == (False, ReplyCode.UNSUPPORTED)


async def test_mission_api_status_served_during_drop() -> None:
    """A slow drop does not block status: queries are served concurrently."""
    async for d in _serve(FakeHandler(drop_delay_s=1.5)):
        drop_task = asyncio.create_task(mission.drop(0.095, connect=d.connect))
        await asyncio.sleep(0.3)
        t0 = asyncio.get_running_loop().time()
        status = await mission.status(connect=d.connect)
        assert status.ok
        assert asyncio.get_running_loop().time() - t0 < 1.0
        assert not drop_task.done()
        assert (await drop_task).ok


async def test_mission_api_timeout() -> None:
    """A daemon that answers too late makes the client raise MissionTimeoutError."""
    async for d in _serve(FakeHandler(drop_delay_s=3.0)):
        with pytest.raises(mission.MissionTimeoutError) as info:
            await mission.drop(0.095, connect=d.connect, timeout_s=1.0)
        assert info.value.code == ReplyCode.TIMEOUT


async def test_mission_api_no_server_unreachable() -> None:
    """With nobody listening, the client fails fast with MissionUnreachableError."""
    t0 = asyncio.get_running_loop().time()
    with pytest.raises(mission.MissionUnreachableError) as info:
        await mission.status(connect=f"tcp/127.0.0.1:{free_port()}", timeout_s=2.0)
    assert info.value.code == ReplyCode.UNREACHABLE
    assert asyncio.get_running_loop().time() - t0 < 2.0


async def test_mission_api_wrong_vehicle_unreachable(daemon: Daemon) -> None:
    """A query for a vehicle nobody serves finds no queryable."""
    with pytest.raises(mission.MissionUnreachableError):
        await mission.status(connect=daemon.connect, vehicle="drone9", timeout_s=2.0)


async def test_mission_api_shutdown_aborts_inflight() -> None:
    """Leaving the server's context replies 'aborted' to a drop still in progress."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(listen=[endpoint])
    try:
        server = MissionApiServer(
            session=session, vehicle="drone1", handler=FakeHandler(drop_delay_s=10.0)
        )
        async with server:
            task = asyncio.create_task(mission.drop(0.095, connect=endpoint, timeout_s=5))
            await asyncio.sleep(0.5)
        report = await task
        assert (report.accepted, report.code) == (False, ReplyCode.ABORTED)
    finally:
        session.close()


# -- authentication (companion.wire.signing, companion.daemon.auth) ------------------------
_TOKEN = b"0123456789abcdef0123456789abcdef"


def _authenticator() -> Callable[[dict[str, Any]], str | None]:
    from companion.daemon.auth import RequestAuthenticator

    return RequestAuthenticator(_TOKEN, vehicle="drone1")


async def test_mission_api_auth_refuses_and_accepts() -> None:
    """No token and a wrong token are refused before the handler, ``status`` included; a
    valid one passes."""
    async for d in _serve(FakeHandler(), authenticator=_authenticator()):
        r = await mission.drop(0.095, connect=d.connect)
        assert r.code == ReplyCode.UNAUTHENTICATED
        r = await mission.drop(0.095, connect=d.connect, token=b"wrong-token-wrong-token")
        assert r.code == ReplyCode.BAD_TOKEN
        assert d.handler.calls == []
        assert not d.handler.released
        status = await mission.status(connect=d.connect)  # status is authenticated too
        assert (status.accepted, status.code) == (False, ReplyCode.UNAUTHENTICATED)
        assert status.armed is None  # no vehicle state to an unauthenticated querier
        assert (await mission.status(connect=d.connect, token=_TOKEN)).ok
        bad = await mission.drop(math.nan, connect=d.connect, token=_TOKEN)
        assert bad.code == ReplyCode.INVALID_MASS  # authenticated, then refused on the mass
        ok = await mission.drop(0.095, connect=d.connect, token=_TOKEN)
        assert ok.ok
        assert d.handler.released


async def test_mission_api_auth_replay_refused() -> None:
    """The same signed request sent twice is refused the second time (replayed)."""
    from companion.wire.signing import sign_request

    async for d in _serve(FakeHandler(), authenticator=_authenticator()):
        body = {"v": 1, "cmd": "takeoff", "vehicle": "drone1", "alt_m": 1.0}
        body = sign_request(body, _TOKEN, vehicle="drone1")
        payload = json.dumps(body).encode()
        key = "companion/drone1/takeoff"
        first = await asyncio.to_thread(raw_query, d.connect, key, payload)
        again = await asyncio.to_thread(raw_query, d.connect, key, payload)
        assert first["accepted"]
        assert (again["accepted"], again["code"]) == (False, ReplyCode.REPLAYED)
        assert [c[0] for c in d.handler.calls] == ["takeoff"]


async def test_mission_api_other_vehicle_refused(daemon: Daemon) -> None:
    """A body naming another vehicle is refused even on this vehicle's key."""
    payload = b'{"v": 1, "cmd": "land", "vehicle": "drone2"}'
    reply = await asyncio.to_thread(raw_query, daemon.connect, "companion/drone1/land", payload)
    assert reply["code"] == ReplyCode.MALFORMED
    assert daemon.handler.calls == []


def test_mission_client_token_without_auth_module(monkeypatch: pytest.MonkeyPatch) -> None:
    """A token with no sign_request available is a client error, not an unsigned request."""
    module = types.ModuleType("companion.wire.signing")
    monkeypatch.setitem(sys.modules, "companion.wire.signing", module)
    import companion.wire

    monkeypatch.setattr(companion.wire, "signing", module, raising=False)
    with pytest.raises(mission.MissionError) as info:
        mission.drop_sync(0.095, token=b"t", connect=f"tcp/127.0.0.1:{free_port()}")
    assert info.value.code == ReplyCode.UNAUTHENTICATED


# -- CLI (subprocess) -----------------------------------------------------------------------
async def run_cli(*argv: str) -> tuple[int, str]:
    """Run ``python -m <argv>`` in a subprocess; (exit status, stdout)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        *argv,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, _err = await asyncio.wait_for(proc.communicate(), timeout=60)
    assert proc.returncode is not None
    return proc.returncode, out.decode()


async def test_mission_cli_drop_accepted_exit_0(daemon: Daemon) -> None:
    """`python -m mission drop 0.095 --json` prints the report and exits 0."""
    code, out = await run_cli(
        "mission", "drop", "0.095", "--dob", "none", "--json", "--connect", daemon.connect
    )
    assert code == 0, out
    reply = json.loads(out)
    assert reply["accepted"]
    assert reply["mass_kg"] == 0.095
    assert reply["dob"] == "none"


@pytest.mark.parametrize("mass", ["heavy", "nan", "-0.5", "0"])
async def test_mission_cli_bad_mass_exit_1(daemon: Daemon, mass: str) -> None:
    """A non-numeric, NaN, negative or zero mass is refused by the server: exit 1."""
    code, out = await run_cli("mission", "drop", mass, "--json", "--connect", daemon.connect)
    assert code == 1, out
    assert json.loads(out)["code"] == "invalid_mass"
    assert daemon.handler.calls == []
    assert not daemon.handler.released


async def test_mission_cli_readable_lines(daemon: Daemon) -> None:
    """Without --json the CLI prints one readable line per reply."""
    code, out = await run_cli("mission", "status", "--connect", daemon.connect)
    assert code == 0
    assert out.startswith("status: ")
    assert "armed=True" in out
    code, out = await run_cli("mission", "drop", "heavy", "--connect", daemon.connect)
    assert code == 1
    assert out.startswith("drop refused (invalid_mass)")
    code, out = await run_cli("mission", "goto", "1", "2", "--connect", daemon.connect)
    assert code == 1
    assert "unsupported" in out
    code, out = await run_cli("mission", "takeoff", "1.5", "--connect", daemon.connect)
    assert (code, out.strip()) == (0, "takeoff done (ok)")


async def test_mission_cli_no_daemon_exit_3() -> None:
    """With no daemon the CLI prints an 'unreachable' reply and exits 3."""
    code, out = await run_cli(
        "mission", "land", "--json", "--connect", f"tcp/127.0.0.1:{free_port()}"
    )
    assert code == 3
    assert json.loads(out)["code"] == "unreachable"


async def test_mission_cli_token_file(tmp_path: Path) -> None:
    """--token-file signs the request: the right token exits 0, a wrong one exits 1."""
    good, bad = tmp_path / "good.token", tmp_path / "bad.token"
    good.write_bytes(_TOKEN + b"\n")
    bad.write_bytes(b"ffffffffffffffffffffffffffffffff")
    for p in (good, bad):
        p.chmod(0o600)
    async for d in _serve(FakeHandler(), authenticator=_authenticator()):
        code, out = await run_cli(
            "mission", "drop", "0.095", "--json", "--connect", d.connect, "--token-file", str(bad)
        )
        assert code == 1
        assert json.loads(out)["code"] == "bad_token"
        code, out = await run_cli(
            "mission", "drop", "0.095", "--json", "--connect", d.connect, "--token-file", str(good)
        )
        assert code == 0, out
        assert _TOKEN.decode() not in out


async def test_mission_example_delivery(daemon: Daemon) -> None:
    """The delivery example takes off, falls back to hovering (no goto), drops and lands."""
    code, out = await run_cli(
        "mission.examples.delivery",
        "--x-m",
        "1.0",
        "--y-m",
        "0.5",
        "--hover-s",
        "0",
        "--connect",
        daemon.connect,
    )
    assert code == 0, out
    assert "goto not offered" in out
    assert "dropped 0.095 kg" in out
    assert [c[0] for c in daemon.handler.calls] == ["takeoff", "drop", "land"]
