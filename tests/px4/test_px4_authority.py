"""PX4 v1.16 SIH: the autopilot and the pilot win over the daemon; ``land`` preempts; a hung
event loop trips PX4's own offboard-loss failsafe. The daemon runs without systemd (no
``NOTIFY_SOCKET``). A ground station (pymavlink on the rig's forwarded GCS link) stands in
for PX4's own failsafes and for the pilot: PX4 SIH has no RC, and POSCTL needs manual control
(PX4 acknowledges a switch without it but stays in offboard), so the ground station streams
centred MANUAL_CONTROL sticks (a joystick: the SITL's ``COM_RC_IN_MODE`` is 1) and sends
``MAV_CMD_DO_SET_MODE`` POSCTL: the pilot's switch. What the daemon commanded is read
from the rig's record of the API link (``api_commands`` of its state).

``PX4_INSTANCE`` (default 0) chooses the PX4 instance, so that two rigs can run at once.
"""

from __future__ import annotations

import os
import secrets
import threading
import time
from typing import Any

import pytest
from daemon_process import DaemonHandle, running_daemon

from companion.daemon.state_store import StateStore
from companion.wire.session import open_session
from sitl.process import SitlHandle
from sitl.px4sih import px4_sitl_dir, query_state, running_px4_sih, wait_px4_ready

pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(
        px4_sitl_dir() is None, reason="PX4_SITL_DIR does not name a PX4 SITL build (bin/px4)"
    ),
    pytest.mark.timeout(420),
]

INSTANCE = int(os.environ.get("PX4_INSTANCE", "0"))
PAYLOAD_KG = 0.145
_HOVER = "[hover]\nsettle_s = 6.0\nsteady_s = 2.0\n"
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
_MODE_COMMANDS = (MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE)
OFFBOARD_MAIN = 6
COM_OF_LOSS_T_S = 1.0  # PX4's default


def _main_mode(custom_mode: int | None) -> int | None:
    return None if custom_mode is None else (custom_mode >> 16) & 0xFF


class Gcs:
    """pymavlink on the rig's forwarded GCS link."""

    def __init__(self, sitl: SitlHandle) -> None:
        from pymavlink import mavutil

        self.sysid = sitl.sysid
        self.m = mavutil.mavlink_connection(
            sitl.pymavlink_gcs_url, source_system=254, source_component=190
        )
        assert self.m.wait_heartbeat(timeout=15) is not None, "no heartbeat on the GCS link"
        self._lock = threading.Lock()
        self._sticks = threading.Event()

    def start_sticks(self) -> None:
        """Stream centred sticks (MANUAL_CONTROL, 20 Hz) until :meth:`close`."""

        def run() -> None:
            while not self._sticks.is_set():
                with self._lock:
                    self.m.mav.manual_control_send(self.sysid, 0, 0, 500, 0, 0)
                time.sleep(0.05)

        threading.Thread(target=run, name="gcs-sticks", daemon=True).start()

    def set_mode(self, main: int, sub: int) -> int:
        while self.m.recv_match(blocking=False) is not None:  # a full buffer drops the ack
            pass
        with self._lock:
            self.m.mav.command_long_send(
                self.sysid, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, float(main), float(sub), 0, 0, 0, 0
            )
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            ack = self.m.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
            if ack is not None and ack.command == MAV_CMD_DO_SET_MODE:
                return int(ack.result)
        raise AssertionError("no COMMAND_ACK for DO_SET_MODE")

    def main_modes_seen(self, duration_s: float) -> list[int]:
        """PX4's main mode in each heartbeat over ``duration_s`` (diagnostics)."""
        seen: list[int] = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            hb = self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == self.sysid:
                seen.append((hb.custom_mode >> 16) & 0xFF)
        return seen

    def close(self) -> None:
        self._sticks.set()
        time.sleep(0.1)
        self.m.close()


class Rig:
    def __init__(self, sitl: SitlHandle) -> None:
        self.sitl = sitl
        self.session = open_session(connect=[sitl.zenoh_endpoint])

    def state(self) -> dict[str, Any]:
        return query_state(self.session, self.sitl)

    def mode_commands_since(self, t_rig_s: float) -> list[dict[str, Any]]:
        """Mode commands the daemon sent on the API link after rig time ``t_rig_s``."""
        return [
            c
            for c in self.state()["api_commands"]
            if c["command"] in _MODE_COMMANDS and c["t_s"] >= t_rig_s
        ]

    def close(self) -> None:
        self.session.close()


class Background:
    def __init__(self, d: DaemonHandle, *args: str, timeout_s: float = 120.0) -> None:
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


def _fly(tmp_path: Any, *, payload: bool, extra: str = "", token: bytes | None = None) -> Any:
    """Context: (daemon, rig, gcs) hovering at 1 m under the daemon's offboard control."""
    import contextlib

    @contextlib.contextmanager
    def flight() -> Any:
        if payload:
            StateStore(state_dir=tmp_path / "d" / "state", vehicle="drone1").record_attached(
                mass_kg=PAYLOAD_KG, source="operator"
            )
        with (
            running_px4_sih(instance=INSTANCE, payload_kg=PAYLOAD_KG) as sitl,
            running_daemon(
                sitl, tmp_path / "d", mode="thrust", extra=_HOVER + extra, token=token
            ) as d,
        ):
            wait_px4_ready(sitl, timeout_s=60.0)
            rig, gcs = Rig(sitl), Gcs(sitl)
            try:
                rc, reply = d.mission("takeoff", "1.0", timeout_s=120.0)
                assert rc == 0, (reply, d.stderr_text()[-3000:])
                assert d.status()["flight_mode"] == "OFFBOARD"
                yield d, rig, gcs
            finally:
                gcs.close()
                rig.close()

    return flight()


def test_px4_rc_mode_change_during_hover(tmp_path: Any) -> None:
    """A switch to POSCTL (the pilot's RC switch) while the daemon hovers in offboard: the
    daemon stops commanding at once, sends no mode command, PX4 stays in POSCTL; a
    ``takeoff`` in the air does not take control back."""
    with _fly(tmp_path, payload=False) as (d, rig, gcs):
        gcs.start_sticks()
        time.sleep(1.5)  # PX4 counts the manual control as present
        assert d.status()["controlling"]
        t_rig = rig.state()["sim_time_s"]
        assert gcs.set_mode(3, 0) == 0  # POSCTL
        assert _wait(lambda: not d.status()["controlling"], 2.0), (
            gcs.main_modes_seen(2.0),
            d.status(),
        )
        time.sleep(2.0)
        assert rig.mode_commands_since(t_rig) == []
        st = rig.state()
        assert _main_mode(st["px4_custom_mode"]) == 3, st["px4_custom_mode"]
        status = d.status()
        assert status["failsafe"] == "offboard_lost", status
        assert status["mode_overridden_by"] == "POSCTL", status
        rc, r = d.mission("takeoff", "1.0", timeout_s=30.0)
        assert rc == 1, r
        assert r["code"] == "not_offboard", r
        time.sleep(0.5)
        assert rig.mode_commands_since(t_rig) == []
        assert _main_mode(rig.state()["px4_custom_mode"]) == 3


def test_px4_autopilot_land_during_drop(tmp_path: Any) -> None:
    """PX4 switches to AUTO.LAND during a drop (as its battery failsafe would): the drop
    replies ``aborted`` at once, the daemon sends no mode command, and PX4 lands."""
    with _fly(tmp_path, payload=True) as (d, rig, gcs):
        drop = Background(d, "drop", str(PAYLOAD_KG), "--dob", "standard")
        assert _wait(lambda: rig.state()["release_command_s"] is not None, 10.0), "no release"
        time.sleep(1.0)  # inside the 7.7 s window
        t_rig = rig.state()["sim_time_s"]
        t0 = time.monotonic()
        assert gcs.set_mode(4, 6) == 0  # AUTO.LAND
        rc, r = drop.join(5.0)
        assert rc == 1, r
        assert r["code"] == "aborted", r
        assert drop.t_reply_s - t0 < 2.0, drop.t_reply_s - t0
        st = d.status()
        assert not st["controlling"], st
        assert st["mode_overridden_by"] == "LAND", st
        assert _wait(lambda: not rig.state()["px4_armed"], 40.0, poll_s=0.5), "not landed"
        assert rig.mode_commands_since(t_rig) == []


def test_px4_land_during_goto(tmp_path: Any) -> None:
    """``land`` during a ``goto``: accepted at once, the goto replies ``aborted`` and PX4
    lands."""
    with _fly(tmp_path, payload=False) as (d, _rig, _gcs):
        goto = Background(d, "goto", "2.0", "0.0")
        time.sleep(1.5)
        assert d.status()["busy"] == "goto"
        t0 = time.monotonic()
        land = Background(d, "land")
        rc, r = goto.join(10.0)
        assert rc == 1, r
        assert r["code"] == "aborted", r
        assert "preempted by land" in r["error"], r
        assert goto.t_reply_s - t0 < 2.0, goto.t_reply_s - t0
        rc, r = land.join(120.0)
        assert rc == 0, r
        assert d.status()["landed_state"] == "ON_GROUND"


def test_px4_hung_loop_without_systemd(tmp_path: Any) -> None:
    """The daemon's event loop blocked for 3 s (``debug_stall``), no systemd: no setpoint
    reaches PX4, whose offboard-loss failsafe activates within COM_OF_LOSS_T plus a margin
    (its "Failsafe activated" status text) and takes PX4 out of offboard before the stall
    ends (seen in PX4's 1 Hz heartbeat). Afterwards the daemon does not resume
    (``loop_stalled``: PX4 would return to offboard by itself if setpoints came back) and
    sends no mode command; PX4 stays out of offboard."""
    extra = "[debug]\nallow_stall = true\n"
    # debug_stall is served only to signed requests: the daemon gets a token
    token = secrets.token_hex(16).encode()
    with _fly(tmp_path, payload=False, extra=extra, token=token) as (d, rig, gcs):
        t_rig = rig.state()["sim_time_s"]
        while gcs.m.recv_match(blocking=False) is not None:  # only what follows the stall
            pass
        r = d.query("debug_stall", {"v": 1, "cmd": "debug_stall", "duration_s": 3.0})
        assert r["accepted"], r
        t0 = time.monotonic()
        left_s: float | None = None
        texts: list[tuple[float, str]] = []
        while (left_s is None or not texts) and time.monotonic() - t0 < 3.0:
            msg = gcs.m.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != gcs.sysid:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append((round(time.monotonic() - t0, 2), msg.text))
            elif left_s is None and (msg.custom_mode >> 16) & 0xFF != OFFBOARD_MAIN:
                left_s = time.monotonic() - t0
        assert left_s is not None, ("PX4 stayed in offboard", texts)
        failsafe = [t for t, text in texts if text.startswith("Failsafe activated")]
        assert failsafe, texts
        assert failsafe[0] <= COM_OF_LOSS_T_S + 0.3, texts
        modes_after = gcs.main_modes_seen(5.0)  # the stall ends within this
        st = d.status()
        assert not st["controlling"], st
        assert st["failsafe"] == "loop_stalled", st
        assert OFFBOARD_MAIN not in modes_after, modes_after
        assert rig.mode_commands_since(t_rig) == []
        print(
            f"PX4 failsafe text at {failsafe[0]:.2f} s, heartbeat out of offboard at "
            f"{left_s:.2f} s after the stall began; then {st['flight_mode']}"
        )
