"""Authenticated drop API over real processes: with ``auth.token_file`` set, a drop
without a token, with a wrong token, or replayed is refused and the payload stays attached
(SITL events and state); a valid signed drop is accepted. The token never reaches the logs."""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator

import pytest
from daemon_process import DaemonHandle, running_daemon
from sitl_process import running_sitl

from companion.wire.signing import sign_request

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonHandle, bytes]]:
    tmp = tmp_path_factory.mktemp("security")
    plant = tmp / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    token = secrets.token_hex(16).encode()
    token_file = tmp / "token"
    fd = os.open(token_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    os.write(fd, token + b"\n")
    os.close(fd)
    extra = f'[auth]\ntoken_file = "{token_file}"\n[payload]\nassume_attached_on_start = true\n'
    with running_sitl(plant=plant) as sitl, running_daemon(sitl, tmp / "d", extra=extra) as d:
        yield d, token


def _drop_body() -> dict[str, object]:
    return {"v": 1, "cmd": "drop", "mass_kg": 0.095, "dob": "standard"}


def _releases(d: DaemonHandle) -> int:
    return [e.get("kind") for e in d.sitl.read_events()].count("release_command")


def test_security_refusals_and_valid_drop(secured: tuple[DaemonHandle, bytes]) -> None:
    """Unsigned, wrongly signed and replayed drops are refused (nothing released, payload
    attached in the SITL); a signed takeoff and a signed drop (CLI, --token-file) succeed."""
    d, token = secured
    token_file = d.tmp.parent / "token"
    signed = sign_request(_drop_body(), token, vehicle="drone1")
    r = d.query("drop", signed)  # authentic, but on the ground
    assert r["code"] == "not_armed", r
    assert d.query("drop", signed)["code"] == "replayed"
    rc, r = d.mission("takeoff", "1.0", "--token-file", str(token_file), timeout_s=90)
    assert rc == 0, r
    assert d.query("drop", _drop_body())["code"] == "unauthenticated"
    wrong = sign_request(_drop_body(), secrets.token_hex(16).encode(), vehicle="drone1")
    assert d.query("drop", wrong)["code"] == "bad_token"
    assert d.query("drop", signed)["code"] == "replayed"
    rc, r = d.mission("drop", "0.095")  # the CLI without --token-file
    assert rc != 0
    assert r["code"] == "unauthenticated", r
    assert _releases(d) == 0
    state = d.sitl_state()
    assert state["payload_attached"] is True
    assert d.status()["payload_state"] == "attached"
    rc, rep = d.mission(
        "drop", "0.095", "--dob", "standard", "--token-file", str(token_file), timeout_s=60
    )
    assert rc == 0, rep
    assert rep["accepted"]
    assert rep["completed"]
    assert _releases(d) == 1
    assert d.sitl_state()["payload_attached"] is False
    assert token.decode() not in d.stderr_text()
    assert d.sigterm() <= 2.0
    lg = d.log()
    assert not lg.truncated
    assert token.decode() not in (d.tmp / "daemon.toml").read_text()
