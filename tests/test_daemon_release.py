"""A refused release, real processes (SITL, daemon, a GCS): after the take-off a ground
station sets PD_GRIPPER_TYPE = −1 (no gripper), so the autopilot answers DO_GRIPPER
UNSUPPORTED. The hybrid drop replies ``release_refused``, the log shows no sample of d̂_l after
the command, the payload stays ``attached`` and nothing fell; once the gripper is configured
again the next drop releases it (``release_confirmed``, one release in the SITL)."""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

import pytest
from daemon_process import start_daemon
from sitl_process import SitlHandle, running_sitl

from companion.flightlog import read_flight_log

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = pytest.mark.slow

mavlink = mavutil.mavlink


def _gcs_param_set_int(sitl: SitlHandle, name: str, value: int) -> None:
    """PARAM_SET of an INT32 parameter from the SITL's GCS link (PX4's byte-wise encoding),
    checked against the PARAM_VALUE echo."""
    conn = mavutil.mavlink_connection(
        sitl.pymavlink_gcs_url, source_system=255, source_component=190
    )
    try:
        assert conn.wait_heartbeat(timeout=5) is not None
        as_float = struct.unpack("<f", struct.pack("<i", value))[0]
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            conn.mav.param_set_send(1, 1, name.encode(), as_float, mavlink.MAV_PARAM_TYPE_INT32)
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if msg is not None and msg.param_id == name:
                got = struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
                assert got == value, msg
                return
        raise AssertionError(f"no PARAM_VALUE echo for {name}")
    finally:
        conn.close()


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmHWM")


def _unit_memory_max_mb() -> float:
    unit = Path(__file__).resolve().parents[1] / "systemd" / "companion.service"
    (value,) = (
        ln.split("=", 1)[1].strip()
        for ln in unit.read_text().splitlines()
        if ln.startswith("MemoryMax=")
    )
    assert value.endswith("M"), value
    return float(value[:-1])


def _predictor_available() -> bool:
    try:
        from companion.predictor.inference import Predictor

        Predictor.load()
    except Exception:
        return False
    return True


def test_refused_release_plays_no_signal_and_keeps_the_payload(tmp_path: Path) -> None:
    if not _predictor_available():
        pytest.skip("no trained predictor weights: the hybrid learning signal is unavailable")
    plant = tmp_path / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    extra = "[payload]\nassume_attached_on_start = true\n"
    with running_sitl(plant=plant) as sitl:
        d = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
            rc, r = d.mission("takeoff", "1.0", timeout_s=90)
            assert rc == 0, r
            _gcs_param_set_int(sitl, "PD_GRIPPER_TYPE", -1)
            rc, rep = d.mission("drop", "0.095", "--dob", "hybrid", timeout_s=90)
            assert rc != 0
            assert rep["code"] == "release_refused", rep
            assert rep["release_check"] == "release_unconfirmed", rep
            assert rep["release"]["ack_result"] == mavlink.MAV_RESULT_UNSUPPORTED
            assert rep["release"]["payload_after"] == "attached"
            st = d.status()
            assert st["payload_state"] == "attached", st
            assert st["payload_released"] is False
            kinds = [e.get("kind") for e in sitl.read_events()]
            assert kinds.count("release_command") == 0
            assert d.sitl_state()["flight_mode"] == "offboard"

            # The gripper configured again: the payload is still there and goes now.
            _gcs_param_set_int(sitl, "PD_GRIPPER_TYPE", 0)
            rc, rep2 = d.mission("drop", "0.095", "--dob", "standard", timeout_s=90)
            assert rc == 0, rep2
            assert rep2["release_check"] == "release_confirmed", rep2
            assert d.status()["payload_state"] == "released"
            kinds = [e.get("kind") for e in sitl.read_events()]
            assert kinds.count("release_command") == 1
            # The unit's MemoryMax= leaves a margin of two over the daemon's peak resident set
            # through take-off, a hybrid drop (the learning signal computed) and a drop.
            peak_mb = _peak_rss_mb(d.process.pid)
            print(f"daemon peak RSS {peak_mb:.0f} MB")
            assert peak_mb <= _unit_memory_max_mb() / 2
            assert d.sigterm() <= 5.0
        finally:
            d.close_session()
            if d.process.poll() is None:
                d.process.kill()
        lg = read_flight_log(d.log_files()[-1])
        events = [m for _, m in lg["/event"]]
        drops = [m for m in events if m["kind"] == "drop_command"]
        assert len(drops) == 2
        assert drops[0]["dob"] == "hybrid"
        t0 = float(drops[0]["t_s"])
        t1 = float(drops[1]["t_s"])
        checks = [m for m in events if m["kind"] == "release_check"]
        t_ack = float(checks[0]["ack_t_s"])
        assert t0 <= t_ack < t0 + 0.5  # PX4 refuses at once
        dob = [(float(m["t_s"]), m["d_hat_l"]) for _, m in lg["/dob"] if t0 <= m["t_s"] < t1]
        assert len(dob) > 100
        # d̂_l starts with the command and is cut when the refusal arrives: no sample after it
        # (the samples stepped before the ack was in — typically one — may carry d̂_l[0..])
        assert not any(v for t, v in dob if t > t_ack), "d̂_l played after the refusal"
        assert sum(1 for _, v in dob if v) <= 3
        assert [c["check"]["outcome"] for c in checks] == [
            "release_unconfirmed",
            "release_confirmed",
        ]
