"""SITL-backed daemon flights: the SITL, the daemon and the mission client each in their own
process on real loopback sockets (``@pytest.mark.slow``, real time).

One shared PX4 thrust-mode flight covers the refusals, a standard-DOB drop, land, SIGTERM and
the MCAP log; further flights cover no-DOB in position mode, ArduPilot, and hybrid (when the
predictor's learning-signal provider is installed).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from sitl_process import SitlHandle, free_tcp_port, running_sitl

from companion.flightlog import read_flight_log

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent


@dataclass
class Flight:
    sitl: SitlHandle
    daemon: subprocess.Popen[str]
    connect: str
    log_dir: Path
    err_path: Path

    def mission(self, *args: str, timeout_s: float = 60.0) -> tuple[int, dict[str, Any]]:
        """Run ``python -m mission ARGS --json`` in its own process; (exit code, reply)."""
        cmd = [sys.executable, "-m", "mission", *args, "--connect", self.connect, "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=REPO)
        return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])

    def raw_query(self, cmd: str, body: dict[str, Any]) -> dict[str, Any]:
        """A request the CLI cannot send (e.g. a string mass), from a zenoh client."""
        from companion.wire.session import open_session

        s = open_session(connect=[self.connect], mode="client")
        try:
            for reply in s.get(f"companion/drone1/{cmd}", payload=json.dumps(body), timeout=10.0):
                if reply.ok is not None:
                    return dict(json.loads(reply.ok.payload.to_bytes()))
        finally:
            s.close()  # type: ignore[no-untyped-call]
        raise AssertionError("no reply")

    def stop(self) -> float:
        """SIGTERM the daemon; the seconds it took to exit."""
        t0 = time.monotonic()
        self.daemon.send_signal(signal.SIGTERM)
        self.daemon.wait(timeout=10)
        return time.monotonic() - t0

    def log(self) -> Any:
        files = sorted(self.log_dir.glob("*.mcap"))
        assert files, "no flight log"
        return read_flight_log(files[-1])


#: The flights here are on loopback, as a developer runs them: no token.
_AUTH_OFF = "[auth]\nrequired = false\n"


def _start_daemon(sitl: SitlHandle, tmp: Path, *, mode: str, extra: str = "") -> Flight:
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp / "daemon.toml"
    cfg.write_text(
        f'[vehicle]\nmavlink_url = "{sitl.mavsdk_url}"\n'
        f'[zenoh]\nconnect = ["{sitl.zenoh_endpoint}"]\nlisten = ["{listen}"]\n'
        f'[control]\nmode = "{mode}"\n[log]\ndirectory = "{tmp / "logs"}"\n'
        f'[state]\ndirectory = "{tmp / "state"}"\n'
        f"[payload]\nassume_attached_on_start = true\n{_AUTH_OFF if '[auth]' not in extra else ''}"
        f"{extra}"
    )
    err = tmp / "daemon-stderr.log"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=err.open("w"),
        text=True,
        cwd=REPO,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "companion ready" not in line:
        proc.kill()
        raise AssertionError(f"daemon did not start: {err.read_text()[-3000:]}")
    return Flight(sitl, proc, listen, tmp / "logs", err)


@pytest.fixture(scope="module")
def plant_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("plant") / "plant.toml"
    p.write_text("payload_mass_kg = 0.095\n")
    return p


def _flight(
    tmp: Path, plant: Path, *, autopilot: str = "px4", mode: str = "thrust"
) -> Iterator[Flight]:
    with running_sitl(autopilot=autopilot, plant=plant) as sitl:
        f = _start_daemon(sitl, tmp, mode=mode)
        try:
            yield f
        finally:
            if f.daemon.poll() is None:
                f.daemon.kill()
                f.daemon.wait()


@pytest.fixture(scope="module")
def px4_flight(tmp_path_factory: pytest.TempPathFactory, plant_file: Path) -> Iterator[Flight]:
    yield from _flight(tmp_path_factory.mktemp("px4"), plant_file)


def _predictor_available() -> bool:
    try:
        from companion.predictor.inference import Predictor

        Predictor.load()
    except Exception:
        return False
    return True


def _assert_refused(reply: dict[str, Any], code: str) -> None:
    assert reply["accepted"] is False, reply
    assert reply["code"] == code, reply


def test_daemon_sitl_refusals_before_takeoff(px4_flight: Flight) -> None:
    """On the ground: status works, torch is not loaded, a drop is refused (not armed)."""
    rc, st = px4_flight.mission("status")
    assert rc == 0
    assert st["torch_loaded"] is False
    assert st["autopilot"] == "px4"
    assert st["landed_state"] == "ON_GROUND"
    rc, r = px4_flight.mission("drop", "0.095", "--dob", "standard")
    assert rc != 0
    _assert_refused(r, "not_armed")


def test_daemon_sitl_px4_thrust_standard_drop(px4_flight: Flight) -> None:
    """Takeoff; NaN, negative, 0.5 kg and string masses refused; drop(0.095) with the
    standard DOB returns a report; a second drop is refused; the payload went once."""
    rc, r = px4_flight.mission("takeoff", "1.0", timeout_s=90)
    assert rc == 0, r
    for mass, code in (
        ("nan", "invalid_mass"),
        ("-0.1", "invalid_mass"),
        ("0.5", "mass_over_capacity"),
    ):
        rc, r = px4_flight.mission("drop", mass, "--dob", "standard")
        assert rc != 0
        _assert_refused(r, code)
    _assert_refused(
        px4_flight.raw_query("drop", {"v": 1, "cmd": "drop", "mass_kg": "0.095"}), "invalid_mass"
    )
    if not _predictor_available():  # hybrid without a learning signal: refused, never faked
        rc, r = px4_flight.mission("drop", "0.095", "--dob", "hybrid")
        _assert_refused(r, "unsupported")
    assert not [e for e in px4_flight.sitl.read_events() if e.get("kind") == "payload_released"]
    rc, rep = px4_flight.mission("drop", "0.095", "--dob", "standard", timeout_s=60)
    assert rc == 0, (rep["code"], rep["error"])
    assert rep["accepted"]
    assert rep["completed"]
    assert rep["dob"] == "standard"
    assert rep["mass_kg"] == 0.095
    assert 0.0 < rep["l2_m"] < 1.0
    assert 0.0 < rep["max_dev_m"] < 0.15
    assert math.isfinite(rep["ss_err_m"])
    assert rep["log"].endswith(".mcap")
    assert rep["n_samples"] == 770
    assert 0 <= rep["missed_samples"] < 770
    assert 0.005 < rep["max_sample_gap_s"] < 1.0  # a plausible figure; timing is benchmarked
    rc, r = px4_flight.mission("drop", "0.095", "--dob", "standard")
    _assert_refused(r, "already_released")
    kinds = [e.get("kind") for e in px4_flight.sitl.read_events()]
    assert kinds.count("release_command") == 1


def test_daemon_sitl_land_sigterm_and_log(px4_flight: Flight) -> None:
    """Land; SIGTERM exits within 2 s; the MCAP log has every channel, ~100 Hz poses, the drop
    command, the release ack and the report; the SITL saw vision poses."""
    rc, r = px4_flight.mission("land", timeout_s=60)
    assert rc == 0, r
    assert px4_flight.stop() < 2.0
    assert px4_flight.daemon.returncode == 0
    lg = px4_flight.log()
    for topic in ("/config", "/pose", "/telemetry", "/setpoint", "/dob", "/event", "/drop_report"):
        assert lg.get(topic), topic
    assert len(lg["/dob"]) >= 770
    assert len(lg["/pose"]) > len(lg["/dob"])
    kinds = [msg["kind"] for _, msg in lg["/event"]]
    assert "drop_command" in kinds
    assert "release_ack" in kinds
    assert lg["/drop_report"][-1][1]["l2_m"] > 0.0
    assert not lg.truncated
    assert any(e.get("kind") == "vision_started" for e in px4_flight.sitl.read_events())


@pytest.mark.parametrize(
    ("autopilot", "mode", "dob"),
    [
        ("px4", "position", "none"),
        ("px4", "position", "standard"),
        ("ardupilot", "thrust", "standard"),
        ("px4", "thrust", "hybrid"),
    ],
)
def test_daemon_sitl_flavours_and_settings(
    tmp_path: Path, plant_file: Path, autopilot: str, mode: str, dob: str
) -> None:
    """Takeoff, drop(0.095) with the given DOB setting and land, per flavour and mode."""
    if dob == "hybrid" and not _predictor_available():
        pytest.skip("no trained predictor weights: the hybrid learning signal is unavailable")
    for f in _flight(tmp_path, plant_file, autopilot=autopilot, mode=mode):
        rc, r = f.mission("takeoff", "1.0", timeout_s=90)
        assert rc == 0, r
        rc, rep = f.mission("drop", "0.095", "--dob", dob, timeout_s=60)
        assert rc == 0, rep
        assert rep["dob"] == dob
        assert rep["l2_m"] > 0.0
        rc, r = f.mission("land", timeout_s=60)
        assert rc == 0, r
        assert f.stop() < 2.0
        lg = f.log()
        assert len(lg["/setpoint"]) >= 770
        assert lg["/setpoint"][-1][1]["mode"] == mode
        assert [m["kind"] for _, m in lg["/event"]].count("drop_command") == 1
