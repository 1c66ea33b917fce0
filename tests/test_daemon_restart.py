"""State across restarts and a crashed daemon, real processes: drop, SIGKILL the
daemon mid-hover (the SITL's offboard-loss failsafe holds the vehicle; the MCAP written so
far stays readable), restart it on the same state directory at once: a second drop is refused
``already_released``, the SITL shows exactly one release and both runs' logs exist. SIGKILL
between the release command and its ack: the restart reads ``release_pending``, refuses a
drop, replays nothing. A second daemon on a state directory in use refuses to start."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from daemon_process import REPO, start_daemon
from sitl_process import SitlHandle, running_sitl

from companion.flightlog import read_flight_log

pytestmark = pytest.mark.slow


def test_restart_sigkill_then_no_second_release(tmp_path: Path) -> None:
    """Drop → SIGKILL mid-hover → offboard-loss failsafe → hold; restart: payload_state
    ``released``, a second drop refused ``already_released``, one release in the SITL."""
    plant = tmp_path / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    extra = "[payload]\nassume_attached_on_start = true\n"
    with running_sitl(plant=plant) as sitl:
        a = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
            rc, r = a.mission("takeoff", "1.0", timeout_s=90)
            assert rc == 0, r
            rc, rep = a.mission("drop", "0.095", "--dob", "standard", timeout_s=60)
            assert rc == 0, rep
            assert a.sitl_state()["flight_mode"] == "offboard"
            t_kill = time.time()
            a.sigkill()
            log_a = a.log_files()[-1]
            deadline = time.monotonic() + 4.0
            fs: list[dict[str, Any]] = []
            while not fs and time.monotonic() < deadline:
                fs = [
                    e
                    for e in sitl.read_events()
                    if e.get("kind") == "offboard_loss_failsafe" and e["wall_t_s"] >= t_kill
                ]
                time.sleep(0.1)
            assert fs, "no offboard-loss failsafe after SIGKILL"
            assert float(fs[0]["wall_t_s"]) - t_kill < 2.5  # COM_OF_LOSS_T = 1 s
            assert sitl.read_events()  # SITL alive
            time.sleep(0.3)
            assert a.sitl_state()["flight_mode"] == "hold"
            lg = read_flight_log(log_a)  # tolerant reader: up to the last complete chunk
            assert len(lg["/pose"]) > 500
            assert "drop_command" in [m["kind"] for _, m in lg["/event"]]
        finally:
            a.close_session()
            if a.process.poll() is None:
                a.process.kill()
        # At once: the new run's log gets a name of its own (no second-resolution stamp).
        b = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
            logs = b.log_files()
            assert log_a in logs
            assert len(logs) == 2, logs
            st = b.status()
            assert st["payload_state"] == "released", st
            assert st["payload_released"] is True
            rc, r = b.mission("drop", "0.095", "--dob", "standard")
            assert rc != 0
            assert r["code"] == "already_released", r
            kinds = [e.get("kind") for e in sitl.read_events()]
            assert kinds.count("release_command") == 1
            assert b.sigterm() <= 2.0
        finally:
            b.close_session()
            if b.process.poll() is None:
                b.process.kill()


def _wait_event(sitl: SitlHandle, kind: str, timeout_s: float) -> dict[str, Any] | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [e for e in sitl.read_events() if e.get("kind") == kind]
        if found:
            return found[0]
        time.sleep(0.02)
    return None


def test_restart_sigkill_mid_release(tmp_path: Path) -> None:
    """SIGKILL after the SITL received the release command and before its ack (PD_GRIPPER_TO
    2.5 s) and before the 1 s physics check: the state file says ``release_pending``; after a
    restart the status says so, a drop is refused ``already_released`` (never treated as
    attached), the new run logs no drop and no learning signal, and the SITL saw one release.
    While the first daemon runs, a second one on the same state directory refuses to start."""
    plant = tmp_path / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    extra = "[payload]\nassume_attached_on_start = true\n"
    with running_sitl(plant=plant, extra_args=("--param", "PD_GRIPPER_TO=2.5")) as sitl:
        a = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
            with pytest.raises(AssertionError, match="held by another companion process"):
                start_daemon(sitl, tmp_path / "d", extra=extra)
            rc, r = a.mission("takeoff", "1.0", timeout_s=90)
            assert rc == 0, r
            cmd = [sys.executable, "-m", "mission", "drop", "0.095", "--dob", "standard"]
            drop = subprocess.Popen(  # the mission client waits for the reply that never comes
                [*cmd, "--connect", a.connect, "--json"],
                cwd=REPO,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                sent = _wait_event(sitl, "release_command", 30.0)
                assert sent is not None, "the release was never sent"
                a.sigkill()
                t_kill = time.time()
            finally:
                drop.kill()
                drop.wait()
            assert t_kill - float(sent["wall_t_s"]) < 0.9  # before the ack and the check
            state = json.loads((a.state_dir / "payload-state.json").read_text())
            assert state["payload"] == "release_pending", state
            # readable up to its last complete chunk (the last ~1 s, with the drop_command
            # event, may be lost to SIGKILL: the state file is what a restart trusts)
            lg = read_flight_log(a.log_files()[-1])
            assert len(lg["/pose"]) > 100
            assert "release_check" not in [m["kind"] for _, m in lg["/event"]]
            log_a = a.log_files()[-1]
        finally:
            a.close_session()
            if a.process.poll() is None:
                a.process.kill()
        b = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
            st = b.status()
            assert st["payload_state"] == "release_pending", st
            assert st["payload_released"] is True
            rc, r = b.mission("drop", "0.095", "--dob", "hybrid")
            assert rc != 0
            assert r["code"] == "already_released", r
            rc, r = b.mission("drop", "0.095", "--dob", "standard")
            assert r["code"] == "already_released", r
            events = sitl.read_events()
            assert [e.get("kind") for e in events].count("release_command") == 1
            assert b.sigterm() <= 2.0
        finally:
            b.close_session()
            if b.process.poll() is None:
                b.process.kill()
        (log_b,) = set(b.log_files()) - {log_a}
        lg_b = read_flight_log(log_b)
        kinds_b = [m["kind"] for _, m in lg_b["/event"]]
        assert "drop_command" not in kinds_b
        # the restarted daemon never took control: no setpoint, no DOB sample, no d̂_l
        assert not lg_b.get("/setpoint")
        assert not any(m["d_hat_l"] for _, m in lg_b.get("/dob", []))
        assert lg_b["/pose"]  # it ran and logged
