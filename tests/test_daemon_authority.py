"""The autopilot and the pilot always win; ``land`` and ``abort`` preempt; a hung loop reaches
the autopilot. The SITL, the daemon (no systemd: no ``NOTIFY_SOCKET``, no watchdog), the
mission client and a ground station (pymavlink on the SITL's GCS port) each in their own
process or socket, real time.

What the daemon commanded is read from the SITL's side: its ``command`` events name the link a
command came in on, so "the daemon sent no mode command" is the absence of DO_SET_MODE /
NAV_LAND / NAV_TAKEOFF on the API link after the moment in question.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from daemon_process import DaemonHandle, running_daemon
from sitl_process import running_sitl

pytestmark = pytest.mark.slow

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
_MODE_COMMANDS = {MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE}
#: PX4 custom (main, sub) modes sent by the ground station.
POSCTL = (3, 0)
AUTO_LAND = (4, 6)
COM_OF_LOSS_T_S = 1.0  # the SITL's default (PX4's)


class Gcs:
    """A ground station on the SITL's GCS link (pymavlink), standing in for the pilot's RC
    switch or the autopilot's own failsafe switching modes."""

    def __init__(self, url: str) -> None:
        from pymavlink import mavutil

        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        hb = self.m.wait_heartbeat(timeout=10)
        assert hb is not None, "no heartbeat on the GCS link"

    def set_mode(self, main: int, sub: int) -> int:
        """DO_SET_MODE(custom main, sub); the ack's MAV_RESULT."""
        # Drain what queued up since the last call: a full socket buffer would drop the ack.
        while self.m.recv_match(blocking=False) is not None:
            pass
        self.m.mav.command_long_send(
            1, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, float(main), float(sub), 0, 0, 0, 0
        )
        ack = self.m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None, "no COMMAND_ACK"
        return int(ack.result)

    def close(self) -> None:
        self.m.close()


class Background:
    """A mission command in a thread: its reply and when it came (monotonic)."""

    def __init__(self, d: DaemonHandle, *args: str, timeout_s: float = 90.0) -> None:
        self.reply: tuple[int, dict[str, Any]] | None = None
        self.t_reply_s = float("nan")

        def run() -> None:
            self.reply = d.mission(*args, timeout_s=timeout_s)
            self.t_reply_s = time.monotonic()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def join(self, timeout_s: float) -> tuple[int, dict[str, Any]]:
        self.thread.join(timeout_s)
        assert self.reply is not None, "no reply"
        return self.reply


def _wait(pred: Any, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def _api_mode_commands(d: DaemonHandle, since_wall_s: float) -> list[dict[str, Any]]:
    """Mode commands the daemon (the API link) sent since ``since_wall_s``."""
    return [
        e
        for e in d.sitl.read_events()
        if e.get("kind") == "command"
        and e.get("link") == "api"
        and e.get("command") in _MODE_COMMANDS
        and e["wall_t_s"] >= since_wall_s
    ]


def _sitl_mode(d: DaemonHandle) -> str:
    return str(d.sitl_state()["flight_mode"])


def _takeoff(d: DaemonHandle) -> None:
    rc, r = d.mission("takeoff", "1.0", timeout_s=90)
    assert rc == 0, r
    st = d.status()
    assert st["controlling"], st
    assert st["flight_mode"] == "OFFBOARD", st


@pytest.fixture(scope="module")
def hover_flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonHandle, Gcs]]:
    """One PX4 thrust-mode daemon for the tests without a payload (in file order)."""
    tmp = tmp_path_factory.mktemp("authority")
    extra = "[debug]\nallow_stall = true\n"
    # debug_stall is served only to signed requests: the daemon gets a token
    token = secrets.token_hex(16).encode()
    with (
        running_sitl() as sitl,
        running_daemon(sitl, tmp / "daemon", extra=extra, token=token) as d,
    ):
        gcs = Gcs(sitl.pymavlink_gcs_url)
        try:
            yield d, gcs
        finally:
            gcs.close()


def _ensure_hovering(d: DaemonHandle) -> None:
    """Hovering under the daemon's control: from the ground (after the autopilot's
    auto-disarm, so that it cannot disarm during the next take-off)."""
    st = d.status()
    if st["controlling"] and st["flight_mode"] == "OFFBOARD":
        return
    if st["landed_state"] != "ON_GROUND":
        rc, r = d.mission("land", timeout_s=60)
        assert rc == 0, r
    assert _wait(lambda: not d.status()["armed"], 15.0, poll_s=0.2), "not disarmed"
    _takeoff(d)


def test_rc_mode_change_during_hover_ends_control(hover_flight: tuple[DaemonHandle, Gcs]) -> None:
    """An RC-style switch to POSCTL while the daemon hovers in offboard: the daemon stops
    commanding at once and sends no mode command (the vehicle stays in position mode); a
    ``takeoff`` in the air does not take control back; ``land`` is still accepted."""
    d, gcs = hover_flight
    _ensure_hovering(d)
    t_wall = time.time()
    assert gcs.set_mode(*POSCTL) == 0
    assert _wait(lambda: not d.status()["controlling"], 1.0)
    time.sleep(2.0)
    assert _api_mode_commands(d, t_wall) == []
    assert _sitl_mode(d) == "position"
    st = d.status()
    assert st["failsafe"] == "offboard_lost", st
    assert st["mode_overridden_by"] == "POSCTL", st
    assert st["mode_owned"] is False, st
    rc, r = d.mission("takeoff", "1.0", timeout_s=30)
    assert rc == 1, r
    assert r["code"] == "not_offboard", r
    rc, r = d.mission("takeoff", "1.0", "--take-control", timeout_s=30)  # never from POSCTL
    assert rc == 1, r
    assert r["code"] == "not_offboard", r
    time.sleep(0.5)
    assert _sitl_mode(d) == "position"
    assert _api_mode_commands(d, t_wall) == []
    assert not d.status()["controlling"]
    rc, r = d.mission("land", timeout_s=60)
    assert rc == 0, r
    assert [e["command"] for e in _api_mode_commands(d, t_wall)] == [MAV_CMD_NAV_LAND]


def test_land_during_goto_is_accepted_at_once(hover_flight: tuple[DaemonHandle, Gcs]) -> None:
    """``land`` during a long ``goto``: accepted at once (not ``busy``), the goto replies
    ``aborted`` within a second, and the vehicle lands."""
    d, _ = hover_flight
    _ensure_hovering(d)
    goto = Background(d, "goto", "3.0", "0.0")
    time.sleep(1.5)
    assert d.status()["busy"] == "goto"
    t_land = time.monotonic()
    land = Background(d, "land")
    rc, r = goto.join(10.0)
    assert rc == 1, r
    assert r["code"] == "aborted", r
    assert "preempted by land" in r["error"], r
    assert goto.t_reply_s - t_land < 1.5, goto.t_reply_s - t_land
    rc, r = land.join(60.0)
    assert rc == 0, r
    assert d.sitl_state()["landed_state"] == 1  # MAV_LANDED_STATE_ON_GROUND


def test_abort_during_goto_hands_back_to_hold(hover_flight: tuple[DaemonHandle, Gcs]) -> None:
    """``abort`` during a ``goto``: replies at once, the goto replies ``aborted``, commanding
    stops and the autopilot holds (the daemon's offboard mode was handed back). A ``takeoff``
    in the air then takes control again: the mode is the hold the daemon handed back to."""
    d, _ = hover_flight
    _ensure_hovering(d)
    goto = Background(d, "goto", "3.0", "0.0")
    time.sleep(1.5)
    t_wall = time.time()
    t0 = time.monotonic()
    rc, r = d.mission("abort", timeout_s=10)
    dt_abort_s = time.monotonic() - t0
    assert rc == 0, r
    assert r["hold_commanded"] is True, r
    assert r["preempted"] == "goto", r
    rc, r = goto.join(5.0)
    assert rc == 1, r
    assert r["code"] == "aborted", r
    assert dt_abort_s < 3.0, dt_abort_s
    assert not d.status()["controlling"]
    assert _wait(lambda: _sitl_mode(d) == "hold", 2.0)
    modes = [e for e in _api_mode_commands(d, t_wall) if e["command"] == MAV_CMD_DO_SET_MODE]
    assert [m["params"][1:3] for m in modes] == [[4.0, 3.0]], modes  # AUTO.LOITER (hold)
    _takeoff(d)


def test_hung_loop_without_systemd_trips_autopilot_failsafe(
    hover_flight: tuple[DaemonHandle, Gcs],
) -> None:
    """The event loop blocked for 3 s (``debug_stall``), no systemd watchdog: no setpoint
    reaches the autopilot, so its own offboard-loss failsafe fires within COM_OF_LOSS_T plus
    a margin; afterwards the daemon has not resumed (``loop_stalled``) and sends no mode
    command, so the autopilot keeps its hold."""
    d, _ = hover_flight
    _ensure_hovering(d)
    t_wall = time.time()
    r = d.query("debug_stall", {"v": 1, "cmd": "debug_stall", "duration_s": 3.0})
    assert r["accepted"], r

    def failsafe_events() -> list[dict[str, Any]]:
        return [
            e
            for e in d.sitl.read_events()
            if e.get("kind") == "offboard_loss_failsafe" and e["wall_t_s"] >= t_wall
        ]

    assert _wait(lambda: bool(failsafe_events()), COM_OF_LOSS_T_S + 1.0)
    fired_after_s = failsafe_events()[0]["wall_t_s"] - t_wall
    assert fired_after_s <= COM_OF_LOSS_T_S + 0.5, fired_after_s
    time.sleep(3.0)  # the stall is over
    st = d.status()
    assert not st["controlling"], st
    assert st["failsafe"] == "loop_stalled", st
    assert _sitl_mode(d) == "hold"
    assert _api_mode_commands(d, t_wall) == []
    assert -d.sitl_state()["position_ned_m"][2] > 0.5  # held in the air by the autopilot


# ---------------------------------------------------------------- drops (one flight each)


@pytest.fixture
def drop_flight(tmp_path: Path) -> Iterator[tuple[DaemonHandle, Gcs]]:
    plant = tmp_path / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    extra = "[payload]\nassume_attached_on_start = true\n"
    with (
        running_sitl(plant=plant) as sitl,
        running_daemon(sitl, tmp_path / "daemon", extra=extra) as d,
    ):
        gcs = Gcs(sitl.pymavlink_gcs_url)
        try:
            yield d, gcs
        finally:
            gcs.close()


def _start_drop(d: DaemonHandle) -> Background:
    _takeoff(d)
    drop = Background(d, "drop", "0.095", "--dob", "standard", timeout_s=60)
    assert _wait(
        lambda: any(e.get("kind") == "payload_released" for e in d.sitl.read_events()), 5.0
    ), "no release"
    time.sleep(1.0)  # inside the 7.7 s window
    assert d.status()["busy"] == "drop"
    return drop


def test_autopilot_land_during_drop_wins(drop_flight: tuple[DaemonHandle, Gcs]) -> None:
    """The autopilot switches to LAND (as a battery failsafe would) during a drop: the daemon
    stops commanding at once, the drop replies ``aborted``, the daemon sends no mode command
    and the vehicle lands."""
    d, gcs = drop_flight
    drop = _start_drop(d)
    t_wall = time.time()
    t0 = time.monotonic()
    assert gcs.set_mode(*AUTO_LAND) == 0
    rc, r = drop.join(5.0)
    assert rc == 1, r
    assert r["code"] == "aborted", r
    assert drop.t_reply_s - t0 < 1.5, drop.t_reply_s - t0
    st = d.status()
    assert not st["controlling"], st
    assert st["failsafe"] == "offboard_lost", st
    assert st["mode_overridden_by"] == "LAND", st
    assert _wait(lambda: d.sitl_state()["landed_state"] == 1, 15.0)
    assert _api_mode_commands(d, t_wall) == []


def test_land_during_drop_is_accepted_at_once(drop_flight: tuple[DaemonHandle, Gcs]) -> None:
    """``land`` during a drop's window: accepted (not ``busy``), the drop replies ``aborted``
    within a second and the vehicle lands."""
    d, _ = drop_flight
    drop = _start_drop(d)
    t0 = time.monotonic()
    land = Background(d, "land")
    rc, r = drop.join(5.0)
    assert rc == 1, r
    assert r["code"] == "aborted", r
    assert "preempted by land" in r["error"], r
    assert drop.t_reply_s - t0 < 1.5, drop.t_reply_s - t0
    rc, r = land.join(60.0)
    assert rc == 0, r
    assert d.sitl_state()["landed_state"] == 1
