"""Hostile mocap against the live stack: the SITL and the daemon in separate processes over
zenoh and MAVLink loopback, the attacks injected by the SITL (``forged_pose``,
``second_publisher``, see sitl.faults), outcomes read from the daemon's status, the SITL's
truth state and the daemon's flight log.

One PX4 thrust-mode flight for the module, in file order: a forged far-future pose, a forged
pose 1e6 m up, 3 s of a second publisher on the subject's key, SIGTERM last.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from daemon_process import DaemonHandle, running_daemon
from sitl_process import running_sitl

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def d(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonHandle]:
    tmp = tmp_path_factory.mktemp("mocap_gate")
    with running_sitl() as sitl, running_daemon(sitl, tmp / "daemon") as handle:
        yield handle


def _mode_events(d: DaemonHandle, since_wall_s: float) -> list[str]:
    return [
        e["mode"]
        for e in d.sitl.read_events()
        if e.get("kind") == "mode" and e.get("wall_t_s", 0.0) >= since_wall_s
    ]


def _alt_error_m(d: DaemonHandle) -> float:
    return abs(-float(d.sitl_state()["position_ned_m"][2]) - 1.0)


def _hovering(d: DaemonHandle) -> dict[str, Any]:
    st = d.status()
    if not (st["controlling"] and st["flight_mode"] == "OFFBOARD"):
        rc, r = d.mission("takeoff", "1.0", timeout_s=90)
        assert rc == 0, r
        st = d.status()
    assert st["controlling"], st
    assert st["failsafe"] is None, st
    return st


def _watch(d: DaemonHandle, duration_s: float) -> tuple[list[float], list[dict[str, Any]]]:
    """Altitude errors (SITL truth) and daemon status every 0.25 s for ``duration_s``."""
    errors, statuses = [], []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        time.sleep(0.25)
        errors.append(_alt_error_m(d))
        statuses.append(d.status())
    return errors, statuses


def _assert_kept_hovering(d: DaemonHandle, st: dict[str, Any], t_wall: float) -> None:
    assert st["failsafe"] is None, (st["failsafe"], st["mocap"])
    assert st["controlling"], st
    assert st["flight_mode"] == "OFFBOARD", st
    assert d.sitl_state()["flight_mode"] == "offboard"
    assert "hold" not in _mode_events(d, t_wall)


@pytest.mark.parametrize(
    ("attack", "reason"),
    [({"t_offset_s": 3600.0}, "future"), ({"t_offset_s": 0.003, "dz_m": 1e6}, "jump")],
    ids=["far_future", "z_1e6"],
)
def test_mocap_gate_forged_pose_keeps_hovering(
    d: DaemonHandle, attack: dict[str, float], reason: str
) -> None:
    """One forged pose (an hour ahead, or 1e6 m up 3 ms after a genuine one) is refused
    with its reason; every genuine pose after it is accepted (≈100 a second), the vehicle
    keeps hovering in offboard within 8 cm, no failsafe fires."""
    st0 = _hovering(d)
    t_wall, t0 = time.time(), time.monotonic()
    d.fault({"fault": "forged_pose", "count": 1, **attack})
    errors, statuses = _watch(d, 4.0)
    st1 = statuses[-1]
    elapsed_s = time.monotonic() - t0
    m0, m1 = st0["mocap"], st1["mocap"]
    assert m1["gated"][reason] - m0["gated"][reason] == 1, m1
    accepted_hz = (m1["accepted"] - m0["accepted"]) / elapsed_s
    assert accepted_hz > 85.0, (accepted_hz, m1)
    steps_hz = (st1["samples"] - st0["samples"]) / elapsed_s
    assert steps_hz > 85.0, (steps_hz, m1)
    assert max(errors) < 0.08, errors
    # The hover flag (steady for 1 s) flickers when the machine is starved; the truth
    # altitude above is the criterion, the flag must have held within the last second.
    assert any(s["hovering"] for s in statuses[-4:]), ([s["hovering"] for s in statuses], m1)
    assert any("gated" in s["mocap"]["alarms"] for s in statuses), [
        s["mocap"]["alarms"] for s in statuses
    ]
    _assert_kept_hovering(d, st1, t_wall)


def test_mocap_gate_second_publisher_keeps_the_control_rate(d: DaemonHandle) -> None:
    """3 s of a second publisher (its own counter, stamped 5 ms after each genuine pose):
    the control law is stepped ≈100 times a second, not 200; status raises
    ``second_publisher`` and measures 100 Hz; the vehicle keeps hovering."""
    st0 = _hovering(d)
    t_wall, t0 = time.time(), time.monotonic()
    d.fault({"fault": "second_publisher", "duration_s": 3.0, "phase_s": 0.005})
    errors, statuses = _watch(d, 2.5)
    st1 = statuses[-1]
    steps_hz = (st1["samples"] - st0["samples"]) / (time.monotonic() - t0)
    assert 85.0 < steps_hz < 106.0, steps_hz
    alarms = [s["mocap"]["alarms"] for s in statuses]
    assert any("second_publisher" in a for a in alarms), alarms
    rates = [s["mocap"]["rate_hz"] for s in statuses[4:]]
    assert all(r is not None and 85.0 < r < 106.0 for r in rates), rates
    g0, g1 = st0["mocap"]["gated"], st1["mocap"]["gated"]
    over = sum(g1[r] - g0[r] for r in ("rate", "backwards", "duplicate"))
    assert over > 150, g1
    assert max(errors) < 0.08, errors
    time.sleep(1.0)
    _assert_kept_hovering(d, d.status(), t_wall)


def test_mocap_gate_alarms_in_the_flight_log(d: DaemonHandle) -> None:
    """SIGTERM; the finished log holds the ``mocap_alarm`` events of the attacks above."""
    d.sigterm()
    assert d.process.returncode == 0
    events = [m for _, m in d.log()["/event"]]
    on = {e["alarm"] for e in events if e["kind"] == "mocap_alarm" and e["state"] == "on"}
    assert {"gated", "second_publisher"} <= on, on
