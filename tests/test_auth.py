"""Token file, request signing, the request authenticator and the zenoh TLS example config."""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from companion.daemon.auth import (
    REFUSAL_BAD_TOKEN,
    REFUSAL_MALFORMED,
    REFUSAL_REPLAYED,
    REFUSAL_UNAUTHENTICATED,
    RequestAuthenticator,
    authenticator_from_config,
)
from companion.daemon.replay import AnchoredClock, ReplayCache
from companion.wire.session import session_config
from companion.wire.signing import (
    Secret,
    TokenFileError,
    canonical_json,
    load_secret,
    load_token,
    sign_request,
)

TOKEN = b"drone1-token-0123456789abcdef-XYZ"
OTHER_TOKEN = b"drone2-token-0123456789abcdef-XYZ"
NOW_S = 1_767_225_600.0
BODY: dict[str, Any] = {
    "v": 1,
    "cmd": "drop",
    "vehicle": "drone1",
    "mass_kg": 0.095,
    "dob": "hybrid",
    "request_id": "r1",
}
EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "zenoh-tls-example.json5"


class FakeClock:
    def __init__(self, t_s: float = NOW_S) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def _token_file(tmp_path: Path, content: bytes = TOKEN + b"\n", mode: int = 0o600) -> Path:
    path = tmp_path / "mission.token"
    path.write_bytes(content)
    path.chmod(mode)
    return path


# --- token file -------------------------------------------------------------------------


def test_load_token_valid_file(tmp_path: Path) -> None:
    """A 0600 file owned by us is read, and surrounding whitespace stripped."""
    assert load_token(_token_file(tmp_path)) == TOKEN


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660, 0o606])
def test_load_token_refuses_group_or_world_access(tmp_path: Path, mode: int) -> None:
    """Any group/other permission bit is refused, naming the mode and the fix."""
    path = _token_file(tmp_path, mode=mode)
    with pytest.raises(TokenFileError, match=f"{mode:04o}.*chmod 600"):
        load_token(path)


def test_load_token_accepts_owner_read_only(tmp_path: Path) -> None:
    """Mode 0400 is fine."""
    assert load_token(_token_file(tmp_path, mode=0o400)) == TOKEN


@pytest.mark.parametrize("content", [b"", b"  \n\t\n", b"short\n"])
def test_load_token_refuses_empty_or_short(tmp_path: Path, content: bytes) -> None:
    """An empty (or whitespace-only, or too short) token file is refused."""
    with pytest.raises(TokenFileError, match=r"empty|at least"):
        load_token(_token_file(tmp_path, content=content))


def test_load_token_refuses_missing_and_symlink(tmp_path: Path) -> None:
    """A missing file and a symlink (even to a good file) are refused."""
    with pytest.raises(TokenFileError, match="does not exist"):
        load_token(tmp_path / "nope")
    link = tmp_path / "link.token"
    link.symlink_to(_token_file(tmp_path))
    with pytest.raises(TokenFileError, match="symlink"):
        load_token(link)


def test_load_token_refuses_directory(tmp_path: Path) -> None:
    """A directory is not a token file."""
    d = tmp_path / "dir"
    d.mkdir(mode=0o700)
    with pytest.raises(TokenFileError):
        load_token(d)


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_load_token_refuses_other_owner(tmp_path: Path) -> None:
    """A file owned by another user is refused even with mode 0600."""
    path = _token_file(tmp_path)
    os.chown(path, 65534, 65534)
    with pytest.raises(TokenFileError, match="owned by uid 65534"):
        load_token(path)


def test_load_token_error_never_contains_token(tmp_path: Path) -> None:
    """Refusal messages name the file and mode, never the content."""
    path = _token_file(tmp_path, mode=0o644)
    with pytest.raises(TokenFileError) as info:
        load_token(path)
    assert TOKEN.decode() not in str(info.value)
    assert str(path) in str(info.value)


def test_secret_is_redacted() -> None:
    """repr, str, format and pickling of a Secret never reveal it."""
    import pickle

    s = Secret(TOKEN)
    for text in (repr(s), str(s), f"{s}", f"{s!r}", f"{s:>40}", format(s), repr([s])):
        assert TOKEN.decode() not in text
        assert "redacted" in text
    assert s.reveal() == TOKEN
    assert s == Secret(TOKEN)
    assert s != Secret(OTHER_TOKEN)
    with pytest.raises(TypeError):
        pickle.dumps(s)
    with pytest.raises(TypeError):
        hash(s)


def test_load_secret_wraps_token(tmp_path: Path) -> None:
    """load_secret gives a redacted Secret of the same bytes."""
    s = load_secret(_token_file(tmp_path))
    assert s.reveal() == TOKEN
    assert TOKEN.decode() not in repr(s)


# --- signing and checking ---------------------------------------------------------------


def test_canonical_json_sorted_compact() -> None:
    """Canonical JSON sorts keys at every level and has no whitespace."""
    assert canonical_json({"b": {"y": 1, "x": [1, 2]}, "a": "é"}) == (
        b'{"a":"\\u00e9","b":{"x":[1,2],"y":1}}'
    )
    with pytest.raises(ValueError):
        canonical_json({"x": float("nan")})


def test_sign_request_adds_auth_and_keeps_body() -> None:
    """sign_request returns a copy with auth {ts, nonce, mac}; the input is untouched."""
    body = dict(BODY)
    signed = sign_request(body, TOKEN, now_s=NOW_S, nonce="n" * 32)
    assert body == BODY
    assert {k: v for k, v in signed.items() if k != "auth"} == BODY
    assert set(signed["auth"]) == {"ts", "nonce", "mac"}
    assert signed["auth"]["ts"] == NOW_S
    assert len(signed["auth"]["mac"]) == 64
    # Deterministic for a given ts and nonce, independent of key order.
    again = sign_request(dict(reversed(list(BODY.items()))), TOKEN, now_s=NOW_S, nonce="n" * 32)
    assert again["auth"] == signed["auth"]


def test_sign_request_mac_matches_independent_hmac() -> None:
    """The MAC is HMAC-SHA256 over canonical {"body", "nonce", "ts"}, checked with hmac
    directly."""
    import hashlib
    import hmac

    def reference(envelope: dict[str, Any]) -> str:
        message = json.dumps(envelope, sort_keys=True, separators=(",", ":")).encode()
        return hmac.new(TOKEN, message, hashlib.sha256).hexdigest()

    nonce = "abcdefghijklmnop"
    signed = sign_request(BODY, TOKEN, now_s=NOW_S, nonce=nonce)
    assert signed["auth"]["mac"] == reference({"body": BODY, "nonce": nonce, "ts": NOW_S})
    unnamed = {k: v for k, v in BODY.items() if k != "vehicle"}
    named = sign_request(unnamed, TOKEN, vehicle="drone1", now_s=NOW_S, nonce=nonce)
    assert named == signed  # vehicle= fills in the body's vehicle field before signing
    with pytest.raises(ValueError):
        sign_request(BODY, TOKEN, vehicle="drone2")


def test_sign_request_random_nonces_differ() -> None:
    """Default nonces are random: two signatures of the same body differ."""
    a = sign_request(BODY, TOKEN, now_s=NOW_S)
    b = sign_request(BODY, TOKEN, now_s=NOW_S)
    assert a["auth"]["nonce"] != b["auth"]["nonce"]
    assert a["auth"]["mac"] != b["auth"]["mac"]


def test_authenticator_accepts_valid_request() -> None:
    """A correctly signed, fresh request is accepted (None)."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    assert check(sign_request(BODY, TOKEN, now_s=NOW_S)) is None
    assert check(sign_request(BODY, Secret(TOKEN), now_s=NOW_S + 4.0)) is None


def test_authenticator_refuses_missing_auth() -> None:
    """No auth block, or a malformed one, is 'unauthenticated'."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    good = sign_request(BODY, TOKEN, now_s=NOW_S)["auth"]
    assert check(dict(BODY)) == REFUSAL_UNAUTHENTICATED
    bad_blocks: list[Any] = [
        "x",
        {},
        {**good, "mac": None},
        {**good, "mac": "zz"},
        {**good, "ts": "now"},
        {**good, "ts": True},
        {**good, "ts": float("inf")},
        {**good, "nonce": "short"},
        {**good, "nonce": 12345678901234567890},
    ]
    for block in bad_blocks:
        assert check({**BODY, "auth": block}) == REFUSAL_UNAUTHENTICATED, block


def test_authenticator_refuses_wrong_token() -> None:
    """A request signed with another vehicle's token is 'bad_token'."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    assert check(sign_request(BODY, OTHER_TOKEN, now_s=NOW_S)) == REFUSAL_BAD_TOKEN


def test_authenticator_refuses_tampered_body() -> None:
    """Changing any signed field (vehicle, command, parameters) after signing is 'bad_token'."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    signed = sign_request(BODY, TOKEN, now_s=NOW_S)
    changes: list[dict[str, Any]] = [
        {"vehicle": "drone2"},
        {"cmd": "land"},
        {"mass_kg": 0.5},
        {"dob": "none"},
        {"extra": 1},
    ]
    for change in changes:
        assert check({**signed, **change}) == REFUSAL_BAD_TOKEN, change
    tampered_ts = {**signed, "auth": {**signed["auth"], "ts": NOW_S + 1.0}}
    assert check(tampered_ts) == REFUSAL_BAD_TOKEN
    tampered_mac = {**signed, "auth": {**signed["auth"], "mac": "0" * 64}}
    assert check(tampered_mac) == REFUSAL_BAD_TOKEN
    # The untouched request still passes.
    assert check(signed) is None


def test_authenticator_binds_vehicle_name() -> None:
    """With vehicle= set, a correctly signed request for another vehicle, or one that names no
    vehicle, is refused even with the same token."""
    check = RequestAuthenticator(TOKEN, vehicle="drone1", clock=FakeClock())
    assert check(sign_request({**BODY, "vehicle": "drone2"}, TOKEN, now_s=NOW_S)) == (
        REFUSAL_BAD_TOKEN
    )
    unnamed = {k: v for k, v in BODY.items() if k != "vehicle"}
    assert check(sign_request(unnamed, TOKEN, now_s=NOW_S)) == REFUSAL_BAD_TOKEN
    assert check(sign_request(unnamed, TOKEN, vehicle="drone1", now_s=NOW_S)) is None
    assert check(sign_request(BODY, TOKEN, now_s=NOW_S)) is None
    unbound = RequestAuthenticator(TOKEN, clock=FakeClock())  # no vehicle check at all
    assert unbound(sign_request(unnamed, TOKEN, now_s=NOW_S)) is None


def test_authenticator_refuses_replayed_request() -> None:
    """The same signed request twice: the second is 'replayed'."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    signed = sign_request(BODY, TOKEN, now_s=NOW_S)
    assert check(signed) is None
    assert check(json.loads(json.dumps(signed))) == REFUSAL_REPLAYED


@pytest.mark.parametrize("offset_s", [-5.001, 5.001, -3600.0, 86400.0])
def test_authenticator_refuses_stale_or_future_timestamp(offset_s: float) -> None:
    """A timestamp more than max_skew_s away from now is 'replayed'."""
    check = RequestAuthenticator(TOKEN, max_skew_s=5.0, clock=FakeClock())
    assert check(sign_request(BODY, TOKEN, now_s=NOW_S + offset_s)) == REFUSAL_REPLAYED


def test_authenticator_remembers_nonce_while_timestamp_is_valid() -> None:
    """A replay late within the skew window is still caught; nonces then expire."""
    clock = FakeClock()
    check = RequestAuthenticator(TOKEN, max_skew_s=5.0, clock=clock)
    signed = sign_request(BODY, TOKEN, now_s=NOW_S + 4.9)  # accepted early, ts in the future
    assert check(signed) is None
    clock.t_s = NOW_S + 9.8  # ts is still within 5 s of now: must still be refused
    assert check(signed) == REFUSAL_REPLAYED
    clock.t_s = NOW_S + 60.0
    assert check(sign_request(BODY, TOKEN, now_s=clock.t_s)) is None
    assert check.remembered_nonces == 1  # the old nonce was forgotten


def test_authenticator_nonce_cache_is_bounded() -> None:
    """At max_nonces the authenticator refuses new requests instead of forgetting live nonces."""
    clock = FakeClock()
    check = RequestAuthenticator(TOKEN, replay=ReplayCache(None, max_nonces=8), clock=clock)
    for _ in range(8):
        assert check(sign_request(BODY, TOKEN, now_s=clock.t_s)) is None
    assert check(sign_request(BODY, TOKEN, now_s=clock.t_s)) == REFUSAL_REPLAYED
    assert check.remembered_nonces == 8
    clock.t_s += 11.0  # past the replay window: room again
    assert check(sign_request(BODY, TOKEN, now_s=clock.t_s)) is None
    assert check.remembered_nonces == 1


def test_authenticator_bad_macs_do_not_fill_cache() -> None:
    """Requests without the token never reach the nonce cache."""
    check = RequestAuthenticator(TOKEN, replay=ReplayCache(None, max_nonces=4), clock=FakeClock())
    for _ in range(50):
        assert check(sign_request(BODY, OTHER_TOKEN, now_s=NOW_S)) == REFUSAL_BAD_TOKEN
    assert check.remembered_nonces == 0
    assert check(sign_request(BODY, TOKEN, now_s=NOW_S)) is None


def test_authenticator_refuses_unserialisable_body() -> None:
    """A body without a canonical JSON form (NaN) is 'malformed', not an exception."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    signed = sign_request(BODY, TOKEN, now_s=NOW_S)
    assert check({**signed, "mass_kg": float("nan")}) == REFUSAL_MALFORMED
    assert check(["not", "a", "dict"]) == REFUSAL_MALFORMED  # type: ignore[arg-type]


def test_authenticator_thread_safe_single_acceptance() -> None:
    """The same request raced from 16 threads is accepted exactly once."""
    check = RequestAuthenticator(TOKEN, clock=FakeClock())
    signed = sign_request(BODY, TOKEN, now_s=NOW_S)
    results: list[str | None] = []
    lock = threading.Lock()
    barrier = threading.Barrier(16)

    def worker() -> None:
        barrier.wait()
        code = check(signed)
        with lock:
            results.append(code)

    threads = [threading.Thread(target=worker) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results.count(None) == 1
    assert results.count(REFUSAL_REPLAYED) == 15


def test_authenticator_parameter_validation() -> None:
    """Nonsense parameters are refused at construction."""
    with pytest.raises(ValueError):
        RequestAuthenticator(b"")
    with pytest.raises(ValueError):
        RequestAuthenticator(TOKEN, max_skew_s=0.0)
    with pytest.raises(ValueError):
        RequestAuthenticator(TOKEN, max_skew_s=301.0)
    with pytest.raises(ValueError):
        ReplayCache(None, max_nonces=0)


def test_token_never_in_repr_or_logs(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Neither the token nor its hex appears in any repr or log line, for every outcome."""
    caplog.set_level(logging.DEBUG)
    token = load_token(_token_file(tmp_path))
    check = RequestAuthenticator(token, vehicle="drone1", clock=FakeClock())
    signed = sign_request(BODY, token, vehicle="drone1", now_s=NOW_S)
    results = [
        check.check(signed),
        check.check(signed),
        check.check(dict(BODY)),
        check.check(sign_request(BODY, OTHER_TOKEN, vehicle="drone1", now_s=NOW_S)),
        check.check(sign_request(BODY, token, vehicle="drone1", now_s=NOW_S - 100.0)),
        check.check({**signed, "mass_kg": float("nan")}),
    ]
    assert [r.code for r in results] == [
        None,
        REFUSAL_REPLAYED,
        REFUSAL_UNAUTHENTICATED,
        REFUSAL_BAD_TOKEN,
        REFUSAL_REPLAYED,
        REFUSAL_MALFORMED,
    ]
    logging.getLogger("test").info("authenticator is %r", check)
    text = caplog.text + repr(check) + str(check) + " ".join(r.why for r in results)
    for needle in (TOKEN.decode(), TOKEN.hex(), repr(TOKEN)):
        assert needle not in text


# --- persisted replay cache, reference clock, reply MACs, start-up config ---------------


def test_replay_cache_survives_restart(tmp_path: Path) -> None:
    """A nonce accepted before a restart is refused after it (same state file), while its
    timestamp is still inside the skew window; a fresh request passes."""
    path = tmp_path / "replay-drone1.json"
    clock = FakeClock()
    first = RequestAuthenticator(TOKEN, replay=ReplayCache(path), clock=clock)
    signed = sign_request(BODY, TOKEN, now_s=NOW_S + 3.0)  # stamped ahead, as in the finding
    assert first(signed) is None
    clock.t_s = NOW_S + 1.0  # restarted one second later
    second = RequestAuthenticator(TOKEN, replay=ReplayCache(path), clock=clock)
    result = second.check(signed)
    assert (result.code, result.why) == (REFUSAL_REPLAYED, "nonce already seen")
    assert second(sign_request(BODY, TOKEN, now_s=clock.t_s)) is None
    memory_only = RequestAuthenticator(TOKEN, replay=ReplayCache(None), clock=clock)
    assert memory_only(signed) is None  # what a cache in memory would have accepted


def test_replay_cache_floor_holds_back_a_restored_clock(tmp_path: Path) -> None:
    """After a restart with the wall clock restored 60 s into the past, the reference clock
    starts at the file's newest time: a request forgotten by the cache before the restart
    is still refused by the skew check."""
    path = tmp_path / "replay.json"
    clock = FakeClock()
    check = RequestAuthenticator(TOKEN, replay=ReplayCache(path), clock=clock)
    old = sign_request(BODY, TOKEN, now_s=NOW_S)
    assert check(old) is None
    clock.t_s = NOW_S + 100.0
    assert check(sign_request(BODY, TOKEN, now_s=clock.t_s)) is None  # forgets `old`
    cache = ReplayCache(path)
    assert cache.floor_s == NOW_S + 100.0
    restored = AnchoredClock(floor_s=cache.floor_s, wall=lambda: NOW_S - 60.0)
    after = RequestAuthenticator(TOKEN, replay=cache, clock=restored.now_s)
    assert after.check(old).code == REFUSAL_REPLAYED
    assert "timestamp" in after.check(old).why


def test_replay_cache_unreadable_file_starts_empty(tmp_path: Path) -> None:
    """A corrupt cache file is reported and replaced, never a crash."""
    path = tmp_path / "replay.json"
    path.write_bytes(b"[" * 5000)
    cache = ReplayCache(path)
    assert len(cache) == 0
    assert cache.check_and_add("n" * 16, NOW_S, NOW_S, 5.0)
    assert json.loads(path.read_bytes())["nonces"] == {"n" * 16: NOW_S}


def test_anchored_clock_ignores_steps_back_follows_steps_forward() -> None:
    """The reference advances with the monotonic clock: a wall-clock step back (NTP) does not
    move it back; a step forward (the clock set after boot) is followed."""
    wall, mono = [NOW_S], [10.0]
    clock = AnchoredClock(wall=lambda: wall[0], monotonic=lambda: mono[0])
    mono[0], wall[0] = 12.0, NOW_S - 30.0  # 2 s later, the wall clock stepped back 30 s
    assert clock.now_s() == NOW_S + 2.0
    mono[0], wall[0] = 13.0, NOW_S + 500.0  # stepped forward
    assert clock.now_s() == NOW_S + 500.0
    mono[0] = 14.0
    assert clock.now_s() == NOW_S + 501.0
    assert AnchoredClock(floor_s=NOW_S + 9.0, wall=lambda: NOW_S).now_s() >= NOW_S + 9.0


def test_authenticator_skew_judged_on_reference_not_wall_clock() -> None:
    """A request captured and replayed after the Pi's wall clock was stepped back stays
    refused: the default reference is monotonic-anchored."""
    check = RequestAuthenticator(TOKEN, max_skew_s=2.0)
    stale = sign_request(BODY, TOKEN, now_s=time.time() - 30.0)
    assert check.check(stale).code == REFUSAL_REPLAYED


def test_reply_mac_binds_reply_to_request() -> None:
    """A reply MAC verifies only with the request it answers and the right token; a changed
    field breaks it; a request MAC never verifies as a reply MAC (domain prefix)."""
    from companion.wire.signing import sign_reply, verify_reply

    req = sign_request(BODY, TOKEN, now_s=NOW_S)
    other = sign_request(BODY, TOKEN, now_s=NOW_S)
    reply = sign_reply({"v": 1, "accepted": True, "code": "ok", "l2_m": 0.25}, TOKEN,
                       req["auth"]["mac"])  # fmt: skip
    assert verify_reply(json.loads(json.dumps(reply)), TOKEN, req["auth"]["mac"])
    assert not verify_reply(reply, TOKEN, other["auth"]["mac"])
    assert not verify_reply(reply, OTHER_TOKEN, req["auth"]["mac"])
    assert not verify_reply({**reply, "accepted": False}, TOKEN, req["auth"]["mac"])
    assert not verify_reply({"v": 1, "accepted": True}, TOKEN, req["auth"]["mac"])
    as_reply = {**{k: v for k, v in req.items() if k != "auth"}, "auth": req["auth"]}
    assert not verify_reply(as_reply, TOKEN, req["auth"]["mac"])


def test_authenticator_from_config_requires_a_token(tmp_path: Path) -> None:
    """auth.required (the default) without a token file is a start-up error; an explicit
    required = false runs without; under systemd the token defaults to
    $CONFIGURATION_DIRECTORY/mission.token; a configured but missing file is an error."""
    from companion.config import AuthConfig
    from companion.errors import ConfigError
    from companion.wire.signing import TokenFileError

    state = tmp_path / "state"
    with pytest.raises(ConfigError, match=r"auth\.required"):
        authenticator_from_config(AuthConfig(), vehicle="drone1", state_dir=state)
    off = AuthConfig(required=False)
    assert authenticator_from_config(off, vehicle="drone1", state_dir=state) is None
    with pytest.raises(TokenFileError, match="does not exist"):
        authenticator_from_config(
            AuthConfig(token_file=tmp_path / "missing"), vehicle="drone1", state_dir=state
        )
    conf = tmp_path / "etc"
    conf.mkdir()
    token = _token_file(conf)
    token.rename(conf / "mission.token")
    mp = pytest.MonkeyPatch()
    try:
        mp.setenv("CONFIGURATION_DIRECTORY", str(conf))
        check = authenticator_from_config(AuthConfig(), vehicle="drone1", state_dir=state)
    finally:
        mp.undo()
    assert check is not None
    assert check(sign_request(BODY, TOKEN, vehicle="drone1")) is None
    assert (state / "replay-drone1.json").exists()


# --- the documented zenoh TLS + access-control config -----------------------------------


def test_zenoh_tls_example_parses_with_zenoh() -> None:
    """docs/zenoh-tls-example.json5 is valid for the installed zenoh (unknown keys fail)."""
    conf = zenoh.Config.from_file(str(EXAMPLE))
    tls = json.loads(conf.get_json("transport/link/tls"))
    acl = json.loads(conf.get_json("access_control"))
    assert tls["enable_mtls"] is True
    assert acl["enabled"] is True
    assert acl["default_permission"] == "deny"
    listen = json.loads(conf.get_json("listen/endpoints"))
    assert all(e.startswith(("tls/", "tcp/127.0.0.1:")) for e in listen)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A throw-away CA and certificates for drone1 (server), ground-station and intruder."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("pki")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    _openssl(
        "req", "-x509", *ec, "-keyout", str(d / "ca-key.pem"), "-out", str(d / "ca.pem"),
        "-days", "2", "-subj", "/CN=test-ca",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )  # fmt: skip
    for name, san in [
        ("drone1", "IP:127.0.0.1,DNS:localhost"),
        ("ground-station", "DNS:ground-station"),
        ("intruder", "DNS:intruder"),
        ("vicon-bridge", "DNS:vicon-bridge"),
    ]:
        _openssl(
            "req", *ec, "-keyout", str(d / f"{name}-key.pem"), "-out", str(d / f"{name}.csr"),
            "-subj", f"/CN={name}",
        )  # fmt: skip
        ext = d / f"{name}.ext"
        ext.write_text(
            f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
        )
        _openssl(
            "x509", "-req", "-in", str(d / f"{name}.csr"), "-CA", str(d / "ca.pem"),
            "-CAkey", str(d / "ca-key.pem"), "-CAcreateserial", "-out", str(d / f"{name}.pem"),
            "-days", "2", "-extfile", str(ext),
        )  # fmt: skip
    return d


@pytest.fixture
def tls_vehicle(pki: Path) -> Iterator[tuple[int, int]]:
    """The vehicle side, configured from the example file (paths and endpoints swapped)."""
    example = zenoh.Config.from_file(str(EXAMPLE))
    tls = json.loads(example.get_json("transport/link/tls"))
    tls.update(
        root_ca_certificate=str(pki / "ca.pem"),
        listen_certificate=str(pki / "drone1.pem"),
        listen_private_key=str(pki / "drone1-key.pem"),
        connect_certificate=str(pki / "drone1.pem"),
        connect_private_key=str(pki / "drone1-key.pem"),
    )
    acl = json.loads(example.get_json("access_control"))
    tcp_port, tls_port = _free_port(), _free_port()
    session = zenoh.open(
        session_config(
            listen=[f"tcp/127.0.0.1:{tcp_port}", f"tls/127.0.0.1:{tls_port}"],
            extra_json5={"transport/link/tls": tls, "access_control": acl},
        )
    )

    def reply(query: zenoh.Query) -> None:
        query.reply(query.key_expr, b'{"accepted": true}')

    queryables = [
        session.declare_queryable("companion/drone1/status", reply),
        session.declare_queryable("companion/drone2/status", reply),
    ]
    try:
        yield tcp_port, tls_port
    finally:
        for q in queryables:
            q.undeclare()
        session.close()


def _tls_client(pki: Path, port: int, name: str | None) -> zenoh.Session:
    tls: dict[str, Any] = {
        "root_ca_certificate": str(pki / "ca.pem"),
        "verify_name_on_connect": True,
        "enable_mtls": True,
    }
    if name is not None:
        tls.update(
            connect_certificate=str(pki / f"{name}.pem"),
            connect_private_key=str(pki / f"{name}-key.pem"),
        )
    return zenoh.open(
        session_config(
            connect=[f"tls/127.0.0.1:{port}"],
            mode="client",
            extra_json5={"transport/link/tls": tls},
        )
    )


def _replies(session: zenoh.Session, key: str, *, for_s: float) -> list[bytes]:
    """Query ``key`` until a reply arrives or ``for_s`` passes (declarations propagate)."""
    deadline = time.monotonic() + for_s
    while True:
        got = [r.ok.payload.to_bytes() for r in session.get(key, timeout=0.3) if r.ok]
        if got or time.monotonic() > deadline:
            return got


def test_zenoh_tls_example_mtls_and_acl(pki: Path, tls_vehicle: tuple[int, int]) -> None:
    """With the example config: the ground station's cert may query companion/drone1/**;
    another vehicle's key, another CN, and a peer without a certificate get nothing."""
    tcp_port, tls_port = tls_vehicle
    ground = _tls_client(pki, tls_port, "ground-station")
    try:
        assert _replies(ground, "companion/drone1/status", for_s=5.0) == [b'{"accepted": true}']
        assert _replies(ground, "companion/drone2/status", for_s=1.0) == []
    finally:
        ground.close()

    intruder = _tls_client(pki, tls_port, "intruder")  # valid CA signature, wrong CN
    try:
        assert _replies(intruder, "companion/drone1/status", for_s=1.5) == []
    finally:
        intruder.close()

    with pytest.raises(zenoh.ZError):
        _tls_client(pki, tls_port, None).close()  # mTLS: no certificate, no session

    local = zenoh.open(session_config(connect=[f"tcp/127.0.0.1:{tcp_port}"], mode="client"))
    try:
        assert _replies(local, "companion/drone1/status", for_s=5.0) == [b'{"accepted": true}']
    finally:
        local.close()


def test_zenoh_tls_example_ground_station_cannot_publish_or_serve(
    pki: Path, tls_vehicle: tuple[int, int]
) -> None:
    """With the example config the ground station may only ask: a queryable it declares on
    companion/drone1/** (impersonating the daemon) never answers a query from the vehicle's
    own processes, and a pose it publishes on vicon/drone1/** (forging mocap) never reaches
    a subscriber on the vehicle; an intruder's CN can do neither; the VICON bridge's CN can
    publish poses (and nothing else)."""
    tcp_port, tls_port = tls_vehicle
    local = zenoh.open(session_config(connect=[f"tcp/127.0.0.1:{tcp_port}"], mode="client"))
    got: list[bytes] = []
    sub = local.declare_subscriber("vicon/drone1/**", lambda s: got.append(s.payload.to_bytes()))
    try:
        for name in ("ground-station", "intruder"):
            remote = _tls_client(pki, tls_port, name)
            try:
                forged = remote.declare_queryable(
                    "companion/drone1/status", lambda q: q.reply(q.key_expr, b"forged")
                )
                time.sleep(0.5)  # declarations propagate
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    remote.put("vicon/drone1/pose", b"forged-pose")
                    replies = _replies(local, "companion/drone1/status", for_s=0.3)
                    assert b"forged" not in replies, name
                    assert replies == [b'{"accepted": true}'], name
                forged.undeclare()
            finally:
                remote.close()
        assert got == []
        bridge = _tls_client(pki, tls_port, "vicon-bridge")  # the one allowed to publish
        try:
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:
                bridge.put("vicon/drone1/pose", b"pose")
                time.sleep(0.1)
            assert set(got) == {b"pose"}
            assert _replies(bridge, "companion/drone1/status", for_s=1.0) == []  # may not ask
        finally:
            bridge.close()
    finally:
        sub.undeclare()
        local.close()


def test_deployment_doc_toml_matches_example() -> None:
    """The companion.toml snippet in docs/deployment.md configures zenoh exactly like the
    example json5 (endpoints, TLS block and access control)."""
    import re
    import tomllib

    doc = (EXAMPLE.parent / "deployment.md").read_text()
    blocks = [b for b in re.findall(r"```toml\n(.*?)```", doc, re.S) if "[zenoh.extra" in b]
    assert len(blocks) == 1
    zen = tomllib.loads(blocks[0])["zenoh"]
    from_toml = session_config(
        listen=zen["listen"], connect=zen["connect"], extra_json5=zen["extra"]
    )
    example = zenoh.Config.from_file(str(EXAMPLE))
    for path in (
        "listen/endpoints",
        "connect/endpoints",
        "transport/link/tls",
        "access_control",
        "scouting/multicast/enabled",
    ):
        assert json.loads(from_toml.get_json(path)) == json.loads(example.get_json(path)), path
