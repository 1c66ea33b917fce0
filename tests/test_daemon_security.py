"""The mission API's security over real processes (SITL, daemon, attacker or client each in
its own process, real zenoh on loopback).

With a token: a drop without a token, with a wrong token, or replayed is refused and the
payload stays attached (SITL events and state); a valid signed drop is accepted; ``status``
needs the token too. A hostile process's nested, huge, binary, mistyped and forged requests
are all answered and the API keeps serving. A nonce survives a daemon restart. A daemon
whose mission API dies hands control back and exits non-zero. Without a token and without
``auth.required = false`` the daemon refuses to start. The token never reaches the logs.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from api_attacker import INJECTED_LINE
from daemon_process import REPO, DaemonHandle, running_daemon
from sitl_process import running_sitl

from companion.wire.signing import sign_request

_ATTACHED = "[payload]\nassume_attached_on_start = true\n"


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonHandle]:
    tmp = tmp_path_factory.mktemp("security")
    plant = tmp / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    token = secrets.token_hex(16).encode()
    with (
        running_sitl(plant=plant) as sitl,
        running_daemon(sitl, tmp / "d", extra=_ATTACHED, token=token) as d,
    ):
        yield d


def _drop_body() -> dict[str, object]:
    return {"v": 1, "cmd": "drop", "mass_kg": 0.095, "dob": "standard"}


def _releases(d: DaemonHandle) -> int:
    return [e.get("kind") for e in d.sitl.read_events()].count("release_command")


def _unsigned_cli(d: DaemonHandle, *args: str) -> tuple[int, dict[str, object]]:
    cmd = [sys.executable, "-m", "mission", *args, "--connect", d.connect, "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=REPO)
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_security_refusals_and_valid_drop(secured: DaemonHandle) -> None:
    """Unsigned, wrongly signed and replayed drops are refused (nothing released, payload
    attached in the SITL); the replay is caught by the nonce cache (sent again at once, well
    inside the skew window); unsigned ``status`` is refused; a signed takeoff and a signed
    drop (CLI, --token-file) succeed."""
    d = secured
    assert d.token is not None
    signed = sign_request(_drop_body(), d.token, vehicle="drone1")
    r = d.query("drop", signed)  # authentic, but on the ground
    assert r["code"] == "not_armed", r
    again = d.query("drop", signed)
    assert (again["code"], again["error"]) == ("replayed", "not authenticated: nonce already seen")
    st = d.query("status", {"v": 1, "cmd": "status"}, sign=False)
    assert st["code"] == "unauthenticated", st
    assert "armed" not in st or st["armed"] is None
    rc, r = d.mission("takeoff", "1.0", timeout_s=90)
    assert rc == 0, r
    assert d.query("drop", _drop_body(), sign=False)["code"] == "unauthenticated"
    wrong = sign_request(_drop_body(), secrets.token_hex(16).encode(), vehicle="drone1")
    assert d.query("drop", wrong)["code"] == "bad_token"
    fresh = sign_request({**_drop_body(), "mass_kg": 5.0}, d.token, vehicle="drone1")
    assert d.query("drop", fresh)["code"] == "mass_over_capacity"
    replay = d.query("drop", fresh)
    assert (replay["code"], replay["error"]) == (
        "replayed",
        "not authenticated: nonce already seen",
    )
    rc, r = _unsigned_cli(d, "drop", "0.095")  # the CLI without --token-file
    assert rc != 0
    assert r["code"] == "unauthenticated", r
    assert _releases(d) == 0
    assert d.sitl_state()["payload_attached"] is True
    assert d.status()["payload_state"] == "attached"
    rc, rep = d.mission("drop", "0.095", "--dob", "standard", timeout_s=60)
    assert rc == 0, rep
    assert rep["accepted"]
    assert rep["completed"]
    assert _releases(d) == 1
    assert d.sitl_state()["payload_attached"] is False
    assert d.token.decode() not in d.stderr_text()


@pytest.mark.slow
def test_hostile_requests_answered_api_keeps_serving(secured: DaemonHandle) -> None:
    """An attacker process (no token) sends nested JSON (the request that killed the API
    before), oversized, binary, mistyped, unknown-key, injected-request-id and forged
    requests on status, land, drop and takeoff: each gets a refusal, the daemon keeps running
    and answers a genuine signed status at once; no log line starts with the injected text."""
    d = secured
    p = subprocess.run(
        [sys.executable, str(REPO / "tests" / "api_attacker.py"), d.connect],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=REPO,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    assert lines[-1] == {"done": True}
    answers = {(x["key"].rsplit("/", 1)[1], x["case"]): x["code"] for x in lines[:-1]}
    assert len(answers) == 4 * 15
    expected = {
        "huge": "oversized",
        "bad_token": "bad_token",
        "bad_auth_block": "unauthenticated",
        "injected_request_id": "unauthenticated",  # no auth block: refused before the schema
        "unknown_keys": "unauthenticated",
        "wrong_types": "unauthenticated",
        "big_int": "unauthenticated",  # 4000 digits still parse (Python's limit is 4300)
    }
    for (cmd, case), code in answers.items():
        want = expected.get(case, "malformed")
        assert code == want, (cmd, case, code)
    assert d.process.poll() is None
    t0 = time.monotonic()
    st = d.status()
    assert st["accepted"], st
    assert time.monotonic() - t0 < 2.0
    rc, r = d.mission("status", timeout_s=30)
    assert rc == 0, r
    log = d.stderr_text()
    assert "refused" in log
    assert not any(line.startswith(INJECTED_LINE) for line in log.splitlines())


@pytest.mark.slow
def test_replay_refused_after_fast_restart(tmp_path: Path) -> None:
    """A signed request accepted just before the daemon is killed is refused as a replay
    (nonce) by the restarted daemon: the nonce cache is persisted in the state directory.
    (A 60 s skew window keeps the timestamp valid across a slow restart, so only the nonce
    cache can refuse it.)"""
    token = secrets.token_hex(16).encode()
    skew = "max_skew_s = 60.0\n"
    with running_sitl() as sitl:
        with running_daemon(sitl, tmp_path / "d", token=token, auth_toml=skew) as d:
            signed = sign_request({"v": 1, "cmd": "status"}, token, vehicle="drone1")
            assert d.query("status", signed)["accepted"]
            d.sigkill()
        with running_daemon(sitl, tmp_path / "d", token=token, auth_toml=skew) as d2:
            r = d2.query("status", signed)
            assert (r["code"], r["error"]) == ("replayed", "not authenticated: nonce already seen")
            assert d2.status()["accepted"]  # a fresh signed request passes


@pytest.mark.slow
def test_api_death_hands_back_and_exits_nonzero(tmp_path: Path) -> None:
    """If the mission API's task dies (here: its intake thread killed by an injected
    BaseException, which no request check catches), the daemon hands control back to the
    autopilot and exits with status 1, so systemd restarts it."""
    inject = (
        "import sys\n"
        "import companion.daemon.mission_api as m\n"
        "orig = m.MissionApiServer._admit\n"
        "def admit(self, cmd, query):\n"
        "    if cmd == 'land':\n"
        "        raise KeyboardInterrupt('injected: intake thread dies')\n"
        "    return orig(self, cmd, query)\n"
        "m.MissionApiServer._admit = admit\n"
        "from companion.cli import main\n"
        "sys.exit(main())\n"
    )
    argv = [sys.executable, "-c", inject, "run"]
    with (
        running_sitl() as sitl,
        running_daemon(sitl, tmp_path / "d", extra=_ATTACHED, argv=argv) as d,
    ):
        rc, r = d.mission("takeoff", "1.0", timeout_s=90)
        assert rc == 0, r
        assert d.sitl_state()["flight_mode"] == "offboard"
        for _ in d.session().get("companion/drone1/land", payload=b'{"v": 1}', timeout=1.0):
            pass
        assert d.process.wait(timeout=15) == 1
        assert d.sitl_state()["flight_mode"] != "offboard"
        log = d.stderr_text()
        assert "mission API ended" in log, log[-3000:]
        assert not d.log().truncated


def test_missing_token_is_a_startup_error(tmp_path: Path) -> None:
    """With no token file and no ``auth.required = false`` the daemon does not start: exit
    status 2 and a message naming ``auth.required`` (before it connects to anything)."""
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(
        f'[vehicle]\nmavlink_url = "udpin://127.0.0.1:1"\nconnect_timeout_s = 60\n'
        f'[zenoh]\nconnect = []\nlisten = []\n[state]\ndirectory = "{tmp_path / "state"}"\n'
        f'[log]\ndirectory = "{tmp_path / "logs"}"\n'
    )
    p = subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=50,
        cwd=REPO,
    )
    assert p.returncode == 2, p.stderr[-2000:]
    assert "auth.required" in p.stderr
