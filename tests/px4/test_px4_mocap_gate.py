"""PX4 v1.16 SIH: forged mocap against the live stack. The rig's mocap publisher injects a
pose an hour ahead and a pose 1e6 m up (``forged_pose``, as in the built-in SITL); the daemon
refuses each once, goes on with every genuine pose, forwards none of the forged ones to EKF2
and keeps PX4 hovering in its offboard mode.

``PX4_INSTANCE`` (default 0) chooses the PX4 instance.
"""

from __future__ import annotations

import os
import time
from typing import Any

import pytest
from daemon_process import running_daemon

from sitl.px4sih import px4_sitl_dir, running_px4_sih, wait_px4_ready

pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(
        px4_sitl_dir() is None, reason="PX4_SITL_DIR does not name a PX4 SITL build (bin/px4)"
    ),
    pytest.mark.timeout(300),
]

INSTANCE = int(os.environ.get("PX4_INSTANCE", "0"))
_HOVER = "[hover]\nsettle_s = 6.0\nsteady_s = 2.0\n"
OFFBOARD_MAIN = 6


def _main_mode(custom_mode: int | None) -> int | None:
    return None if custom_mode is None else (custom_mode >> 16) & 0xFF


@pytest.mark.parametrize(
    ("attack", "reason"),
    [({"t_offset_s": 3600.0}, "future"), ({"t_offset_s": 0.003, "dz_m": 1e6}, "jump")],
    ids=["far_future", "z_1e6"],
)
def test_px4_forged_pose_keeps_hovering(
    tmp_path: Any, attack: dict[str, float], reason: str
) -> None:
    with (
        running_px4_sih(instance=INSTANCE) as sitl,
        running_daemon(sitl, tmp_path / "d", mode="thrust", extra=_HOVER) as d,
    ):
        wait_px4_ready(sitl, timeout_s=60.0)
        rc, reply = d.mission("takeoff", "1.0", timeout_s=120.0)
        assert rc == 0, (reply, d.stderr_text()[-3000:])
        st0, t0 = d.status(), time.monotonic()
        d.fault({"fault": "forged_pose", "count": 1, **attack})
        z_m = []
        for _ in range(16):
            time.sleep(0.25)
            z_m.append(float(d.sitl_state()["z_m"]))
        st1 = d.status()
        elapsed_s = time.monotonic() - t0
        m0, m1 = st0["mocap"], st1["mocap"]
        assert m1["gated"][reason] - m0["gated"][reason] == 1, m1
        assert (m1["accepted"] - m0["accepted"]) / elapsed_s > 85.0, m1
        assert (st1["samples"] - st0["samples"]) / elapsed_s > 85.0, st1
        assert st1["failsafe"] is None, st1
        assert st1["controlling"], st1
        assert _main_mode(d.sitl_state()["px4_custom_mode"]) == OFFBOARD_MAIN
        # PX4's EKF2 on vision wanders ±5 cm in hover; a forwarded 1e6 m pose would have sent
        # it (and the vehicle) far off
        assert max(abs(z - 1.0) for z in z_m) < 0.15, z_m
