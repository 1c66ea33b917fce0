"""State across restarts and a crashed daemon, real processes: drop, SIGKILL the
daemon mid-hover (the SITL's offboard-loss failsafe holds the vehicle; the MCAP written so
far stays readable), restart it on the same state directory: a second drop is refused
``already_released`` and the SITL shows exactly one release."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from daemon_process import start_daemon
from sitl_process import running_sitl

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
        time.sleep(1.1)  # a new log file name (second resolution)
        b = start_daemon(sitl, tmp_path / "d", extra=extra)
        try:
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
