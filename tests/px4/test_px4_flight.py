"""The daemon (``companion run``, its own process) flying PX4 SITL/SIH through the rig,
driven by ``python -m mission``: connect, take off, hover in offboard (thrust and position
mode), a standard-DOB drop with its report, land; SIGTERM hands control back to PX4.

Needs a PX4 v1.16 SITL build named by ``PX4_SITL_DIR``; skipped (never passed) otherwise.
"""

from __future__ import annotations

import math
import os
import time

import pytest
from daemon_process import running_daemon

from companion.daemon.state_store import StateStore
from companion.wire.session import open_session
from sitl.px4sih import px4_sitl_dir, query_state, running_px4_sih, wait_px4_ready

pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(
        px4_sitl_dir() is None, reason="PX4_SITL_DIR does not name a PX4 SITL build (bin/px4)"
    ),
    pytest.mark.timeout(420),
]

PAYLOAD_KG = 0.145
#: The PX4 instance (``PX4_INSTANCE``, default 0): another instance lets two rigs run at once.
INSTANCE = int(os.environ.get("PX4_INSTANCE", "0"))
#: PX4 custom_mode of AUTO.LOITER (Hold)
PX4_MODE_HOLD = (4 << 16) | (3 << 24)
_HOVER = "[hover]\nsettle_s = 6.0\nsteady_s = 2.0\n"
_STALE_HOLD = '[failsafe]\nstale_mocap_action = "hold"\n'
#: The rig's vehicle for the release check: SIH_MASS = 1.0 kg + payload, thrust linear in
#: the command (SIH, THR_MDL_FAC 0).
_RIG_CONTROL = "vehicle_mass_kg = 1.0\n"
_RIG_CHECK = "[payload.release_check]\nthrust_curve_k = 0.0\n"


def _attach(tmp_path, mass_kg):
    """The operator's confirmation that the payload is hooked (the daemon refuses drops of a
    payload it does not know to be attached)."""
    StateStore(state_dir=tmp_path / "d" / "state", vehicle="drone1").record_attached(
        mass_kg=mass_kg, source="operator"
    )


def _rig_state(sitl):
    session = open_session(connect=[sitl.zenoh_endpoint])
    try:
        return query_state(session, sitl)
    finally:
        session.close()


@pytest.mark.parametrize("mode", ["thrust", "position"])
def test_px4_takeoff_hover_standard_drop_land(tmp_path, mode):
    """Take off, hover at 1 m in offboard, drop the payload with the standard DOB (report
    with finite metrics; the rig saw the release and lowered SIH_MASS), land."""
    _attach(tmp_path, PAYLOAD_KG)
    with (
        running_px4_sih(
            instance=INSTANCE, payload_kg=PAYLOAD_KG, events=tmp_path / "events.jsonl"
        ) as sitl,
        running_daemon(
            sitl, tmp_path / "d", mode=mode, extra=_HOVER + _RIG_CHECK, control=_RIG_CONTROL
        ) as d,
    ):
        wait_px4_ready(sitl, timeout_s=60.0)
        rc, reply = d.mission("takeoff", "1.0", timeout_s=120.0)
        assert rc == 0, (reply, d.stderr_text()[-3000:])
        assert reply["code"] == "ok", (reply, d.stderr_text()[-3000:])
        st = d.status()
        assert st["flight_mode"] == "OFFBOARD", st
        assert st["hovering"], st
        assert st["mode"] == mode, st
        assert st["alt_m"] == pytest.approx(1.0, abs=0.1)
        assert st["autopilot"] == "px4"
        assert st["vision_sent"] > 100
        truth = _rig_state(sitl)
        assert truth["z_m"] == pytest.approx(1.0, abs=0.15), truth
        assert truth["sih_mass_kg"] == pytest.approx(1.0 + PAYLOAD_KG, abs=1e-6)

        rc, rep = d.mission("drop", str(PAYLOAD_KG), "--dob", "standard", timeout_s=120.0)
        assert rc == 0, rep
        assert rep["accepted"], rep
        assert rep["code"] == "ok", rep
        assert rep["dob"] == "standard"
        assert rep["release_result"] == 0
        assert rep["release_check"] == "release_confirmed", rep
        assert rep["n_samples"] >= 700  # 7.7 s at 100 Hz
        for key in ("l2_m", "max_dev_m", "ss_err_m"):
            assert math.isfinite(rep[key]), rep
        assert 0.0 < rep["max_dev_m"] < 0.6, rep
        truth = _rig_state(sitl)
        assert truth["sih_mass_kg"] == pytest.approx(1.0, abs=1e-6)
        assert truth["release_command_s"] is not None

        rc, reply = d.mission("land", timeout_s=120.0)
        assert rc == 0, reply
        assert reply["code"] == "ok", reply
        assert d.status()["landed_state"] == "ON_GROUND"
        assert d.sigterm() < 10.0
        assert d.process.returncode == 0
    events = sitl.read_events()
    released = [e for e in events if e["kind"] == "released"]
    commands = [e for e in events if e["kind"] == "release_command"]
    assert len(released) == 1
    assert len(commands) == 1
    assert released[0]["t_s"] - commands[0]["t_s"] < 0.5
    log = d.log()
    assert any(m.get("kind") == "drop_command" for _, m in log.get("/event", []))


def test_px4_sigterm_in_offboard_hands_back_to_hold(tmp_path):
    """SIGTERM of the daemon hovering in offboard: it exits promptly and PX4 holds the
    vehicle in the air (Hold). With the vision estimator PX4 navigates on the mocap the
    daemon forwarded: some 4 s later its EKF has no position and PX4 lands blind (its
    failsafe), which this test does not wait for."""
    _attach(tmp_path, PAYLOAD_KG)
    with (
        running_px4_sih(instance=INSTANCE, payload_kg=PAYLOAD_KG) as sitl,
        running_daemon(sitl, tmp_path / "d", mode="thrust", extra=_HOVER) as d,
    ):
        wait_px4_ready(sitl, timeout_s=60.0)
        rc, reply = d.mission("takeoff", "1.0", timeout_s=120.0)
        assert rc == 0, reply
        assert reply["code"] == "ok", reply
        assert d.status()["flight_mode"] == "OFFBOARD"
        assert d.sigterm() < 10.0
        assert d.process.returncode == 0
        # the vision forward stopped with the daemon: PX4 holds on its estimate, briefly
        time.sleep(2.0)
        truth = _rig_state(sitl)
        assert truth["px4_custom_mode"] == PX4_MODE_HOLD, truth
        assert truth["px4_armed"], truth
        assert truth["z_m"] > 0.6, truth


def test_px4_mocap_dropout_failsafe_hands_back(tmp_path):
    """A 1 s mocap dropout (the rig withholds the poses) while hovering in offboard: the
    daemon's stale-mocap failsafe hands control back to PX4, which holds the vehicle."""
    _attach(tmp_path, PAYLOAD_KG)
    with (
        running_px4_sih(instance=INSTANCE, payload_kg=PAYLOAD_KG) as sitl,
        # hold, not the lab default land: the rig's PX4 keeps a position estimate through a
        # 1 s dropout, and the test checks that control is handed back and kept by PX4
        running_daemon(
            sitl, tmp_path / "d", mode="thrust", extra=_HOVER + _STALE_HOLD
        ) as d,
    ):
        wait_px4_ready(sitl, timeout_s=60.0)
        rc, reply = d.mission("takeoff", "1.0", timeout_s=120.0)
        assert rc == 0, reply
        assert reply["code"] == "ok", reply
        assert d.fault({"fault": "mocap_dropout", "duration_s": 1.0})["accepted"]
        time.sleep(2.0)
        st = d.status()
        assert st["failsafe"] == "stale_mocap", st
        assert not st["controlling"], st
        truth = _rig_state(sitl)
        assert truth["px4_custom_mode"] == PX4_MODE_HOLD, truth
        assert truth["px4_armed"], truth
        assert truth["z_m"] > 0.6, truth
        rc, rep = d.mission("drop", str(PAYLOAD_KG), "--dob", "standard", timeout_s=60.0)
        assert not rep["accepted"], rep  # no drop while the failsafe holds
        assert truth["sih_mass_kg"] == pytest.approx(1.0 + PAYLOAD_KG, abs=1e-6)
