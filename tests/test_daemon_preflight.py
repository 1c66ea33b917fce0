"""The daemon refuses to fly an autopilot whose set-up fails the pre-flight checks: the SITL,
the daemon and the mission client in separate processes on loopback (``slow``, real time)."""

from __future__ import annotations

from pathlib import Path

import pytest
from daemon_process import running_daemon
from sitl_process import running_sitl

pytestmark = pytest.mark.slow


def test_daemon_preflight_bad_setup_refuses_takeoff_and_shows_findings(tmp_path: Path) -> None:
    """With PX4's offboard-loss timeout far above the daemon's stale-mocap timeout, takeoff is
    refused ``preflight`` with the parameter and what to set, the vehicle is never armed, and
    ``status`` lists the finding."""
    with (
        running_sitl(autopilot="px4", extra_args=("--param", "COM_OF_LOSS_T=10")) as sitl,
        running_daemon(sitl, tmp_path) as daemon,
    ):
        rc, reply = daemon.mission("takeoff", "1.0", timeout_s=30)
        assert rc != 0
        assert reply["code"] == "preflight"
        assert "COM_OF_LOSS_T" in reply["error"]
        assert "Set COM_OF_LOSS_T to at most" in reply["error"]
        assert daemon.sitl_state()["armed"] is False
        st = daemon.status()
        errors = [f for f in st["preflight"] if f["severity"] == "error"]
        assert [f["parameter"] for f in errors] == ["COM_OF_LOSS_T"]
        assert errors[0]["value"] == 10.0


def test_daemon_preflight_good_setup_has_no_errors(tmp_path: Path) -> None:
    """The SITL as shipped: no preflight error in ``status`` (the flights elsewhere take off)."""
    with running_sitl(autopilot="px4") as sitl, running_daemon(sitl, tmp_path) as daemon:
        st = daemon.status()
        assert [f for f in st["preflight"] if f["severity"] == "error"] == []
