"""The delivery mission end to end (``mission/examples/delivery.py``): take off, ``goto`` a
drop point, hover, drop, land — SITL, daemon and mission script each in its own process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from daemon_process import REPO, running_daemon
from sitl_process import running_sitl

pytestmark = pytest.mark.slow


def test_delivery_mission_flies_to_the_drop_point(tmp_path: Path) -> None:
    """The vehicle is released at the goto point (SITL truth) and lands; the script exits 0."""
    plant = tmp_path / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    extra = "[payload]\nassume_attached_on_start = true\n"
    with running_sitl(plant=plant) as sitl, running_daemon(sitl, tmp_path, extra=extra) as d:
        p = subprocess.run(
            [sys.executable, "-m", "mission.examples.delivery", "--alt-m", "1.2",
             "--x-m", "0.6", "--y-m", "-0.4", "--mass-kg", "0.095", "--dob", "standard",
             "--hover-s", "1.0", "--connect", d.connect],
            capture_output=True, text=True, timeout=180, cwd=REPO,
        )
        assert p.returncode == 0, p.stdout + p.stderr[-2000:]
        events = sitl.read_events()
        released = [e for e in events if e.get("kind") == "payload_released"]
        assert len(released) == 1, events[-20:]
        # mocap frame (x fwd, y left) → NED: north = x, east = −y
        north_m, east_m, down_m = released[0].get("position_ned_m", [None] * 3)
        assert north_m == pytest.approx(0.6, abs=0.1)
        assert east_m == pytest.approx(0.4, abs=0.1)
        assert -down_m == pytest.approx(1.2, abs=0.1)
        state = d.sitl_state()
        assert state["landed_state"] == 1  # MAV_LANDED_STATE_ON_GROUND
        assert state["payload_attached"] is False
