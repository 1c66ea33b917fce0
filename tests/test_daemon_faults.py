"""Fault injection: the SITL and the daemon in separate processes, faults through
the SITL's ``sitl/<subject>/fault`` queryable, outcomes read from the SITL's side (events
JSONL, ``sitl/<subject>/state``) and from the daemon's MCAP log.

One PX4 thrust-mode flight serves the whole module, in file order: short mocap dropout,
malformed-pose flood, 20 % packet loss (all survivable in offboard), then the faults that end
in the autopilot holding (1 s dropout, 3 s link cut, watchdog stall), and SIGTERM last. After
the 1 s dropout the daemon itself handed back to hold, so a ``takeoff`` re-enters offboard from
the air; after the link cut and the stall the autopilot's own failsafe chose the hold, so a
``takeoff`` in the air is refused (``--take-control`` takes it explicitly after the link cut;
after the stall the vehicle lands and takes off again). What the daemon
commanded is read from the SITL's ``command`` events of the API link. The daemon runs with
``NOTIFY_SOCKET`` on a test AF_UNIX socket and ``WATCHDOG_USEC`` set, and with
``debug.allow_stall``.
"""

from __future__ import annotations

import secrets
import socket
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from daemon_process import DaemonHandle, running_daemon
from sitl_process import running_sitl

pytestmark = pytest.mark.slow

_WATCHDOG_USEC = 1_000_000  # pings every 0.5 s


@dataclass
class NotifyListener:
    """An AF_UNIX datagram socket standing in for systemd's notify socket."""

    path: Path
    messages: list[tuple[float, str]] = field(default_factory=list)
    _sock: socket.socket | None = None
    _thread: threading.Thread | None = None

    def start(self) -> None:
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self.path))
        self._sock.settimeout(0.2)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        assert self._sock is not None
        while True:
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def times(self, assignment: str) -> list[float]:
        return [t for t, m in self.messages if assignment in m.split("\n")]

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()


@dataclass
class FaultFlight:
    d: DaemonHandle
    notify: NotifyListener


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultFlight]:
    tmp = tmp_path_factory.mktemp("faults")
    plant = tmp / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n")
    sock_dir = Path(tempfile.mkdtemp(prefix="notify-", dir="/tmp"))  # AF_UNIX: short path
    notify = NotifyListener(sock_dir / "notify.sock")
    notify.start()
    env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": str(_WATCHDOG_USEC)}
    # The SITL's autopilot has a position source besides the mocap, so it can hold (the
    # daemon's default for a mocap lab is land).
    extra = (
        "[debug]\nallow_stall = true\n[payload]\nassume_attached_on_start = true\n"
        '[failsafe]\nstale_mocap_action = "hold"\n'
    )
    try:
        with (
            running_sitl(plant=plant) as sitl,
            # debug_stall is served only to signed requests: the daemon gets a token
            running_daemon(
                sitl, tmp / "daemon", extra=extra, env=env, token=secrets.token_hex(16).encode()
            ) as d,
        ):
            yield FaultFlight(d, notify)
    finally:
        notify.close()


def _mode_events(d: DaemonHandle, since_wall_s: float = 0.0) -> list[str]:
    return [
        e["mode"]
        for e in d.sitl.read_events()
        if e.get("kind") == "mode" and e.get("wall_t_s", 0.0) >= since_wall_s
    ]


MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176


def _api_mode_commands(d: DaemonHandle, since_wall_s: float) -> list[dict[str, Any]]:
    """Mode commands the daemon (the SITL's API link) sent since ``since_wall_s``."""
    return [
        e
        for e in d.sitl.read_events()
        if e.get("kind") == "command"
        and e.get("link") == "api"
        and e.get("command") in (MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE)
        and e["wall_t_s"] >= since_wall_s
    ]


def _land_and_take_off(d: DaemonHandle) -> None:
    """From a mode the daemon did not command: land, wait for the auto-disarm, take off."""
    rc, r = d.mission("land", timeout_s=60)
    assert rc == 0, r
    assert _wait(lambda: not d.status()["armed"], 15.0, poll_s=0.2), "not disarmed"
    _takeoff(d)


def _takeoff(d: DaemonHandle) -> None:
    rc, r = d.mission("takeoff", "1.0", timeout_s=90)
    assert rc == 0, r
    st = d.status()
    assert st["controlling"], st
    assert st["flight_mode"] == "OFFBOARD", st
    assert st["failsafe"] is None, st


def _hovering_in_offboard(d: DaemonHandle) -> DaemonHandle:
    """The state each test starts from; a test that failed half-way leaves the next one
    a fresh take-off rather than its own failure."""
    st = d.status()
    if st["controlling"] and st["flight_mode"] == "OFFBOARD":
        return d
    if st["landed_state"] == "ON_GROUND" or st.get("mode_owned"):
        _takeoff(d)
    else:
        _land_and_take_off(d)
    return d


def _alt_error_m(d: DaemonHandle) -> float:
    state = d.sitl_state()
    return abs(-float(state["position_ned_m"][2]) - 1.0)


def _wait(pred: Any, timeout_s: float, poll_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def test_faults_ready_and_short_mocap_dropout(flight: FaultFlight) -> None:
    """READY=1 was sent; a 0.1 s mocap dropout trips no failsafe: the daemon keeps control
    and the vehicle stays in offboard within tolerance. Status counts the withheld frames
    (``missed_samples``) and the gap (``max_sample_gap_s`` ≥ the dropout, less one frame)."""
    d = flight.d
    assert _wait(lambda: flight.notify.times("READY=1"), 2.0), flight.notify.messages
    _takeoff(d)
    st0 = d.status()
    t_wall = time.time()
    d.fault({"fault": "mocap_dropout", "duration_s": 0.1})
    time.sleep(1.5)
    st = d.status()
    assert st["missed_samples"] - st0["missed_samples"] >= 8, (st0, st)
    assert st["max_sample_gap_s"] >= 0.08, st
    assert st["failsafe"] is None, st
    assert st["controlling"], st
    assert d.sitl_state()["flight_mode"] == "offboard"
    assert "hold" not in _mode_events(d, t_wall)
    assert _alt_error_m(d) < 0.08


def test_faults_malformed_pose_flood(flight: FaultFlight) -> None:
    """2 s of garbage poses at 1 kHz: counted by reason and ignored; the vehicle keeps
    hovering in offboard within tolerance."""
    d = _hovering_in_offboard(flight.d)
    before = d.status()["mocap"]["malformed_total"]
    t_wall = time.time()
    d.fault({"fault": "malformed_poses", "duration_s": 2.0, "rate_hz": 1000.0})
    errors = []
    for _ in range(8):
        time.sleep(0.3)
        errors.append(_alt_error_m(d))
    time.sleep(0.5)
    st = d.status()
    assert st["mocap"]["malformed_total"] - before > 1000, st["mocap"]
    assert st["failsafe"] is None, st
    assert st["controlling"], st
    assert st["hovering"], st
    assert max(errors) < 0.08, errors
    assert "hold" not in _mode_events(d, t_wall)


def test_faults_mavlink_packet_loss_20pct(flight: FaultFlight) -> None:
    """20 % MAVLink loss for 5 s both ways: setpoints at 100 Hz keep the autopilot's
    offboard-loss timer (1 s) far from firing, so the vehicle stays in offboard and hovers.

    HEARTBEAT comes at 1 Hz, and MAVSDK counts a link lost after 3 s without one: two
    heartbeats lost in a row (4 % a pair at 20 % loss) can end the link. The daemon must
    then take the link-lost path (stop commanding, no offboard resumed) instead."""
    d = _hovering_in_offboard(flight.d)
    before = d.status()
    t_wall = time.time()
    d.fault({"fault": "mavlink_loss", "fraction": 0.2, "duration_s": 5.0})
    errors = []
    for _ in range(10):
        time.sleep(0.5)
        errors.append(_alt_error_m(d))
    # MAVSDK declares the link lost 3 s after the last heartbeat: a loss late in the window
    # shows up only after it, so judge the outcome after that.
    time.sleep(3.5)
    offboard_loss = [
        e
        for e in d.sitl.read_events()
        if e.get("kind") == "offboard_loss_failsafe" and e["wall_t_s"] >= t_wall
    ]
    st = d.status()
    if st["reconnects"] > before["reconnects"] or not st["link_up"]:
        # The daemon stopped sending at the link loss, so the autopilot's own failsafe may
        # have fired since: that hold is the autopilot's, not the daemon's.
        assert not st["controlling"], st
        assert "offboard" not in _mode_events(d, t_wall), "offboard resumed"
        assert _wait(lambda: d.status()["link_up"], 4.0)
        assert _api_mode_commands(d, t_wall) == [], "a mode command after the link loss"
        _hovering_in_offboard(d)
        return
    assert not offboard_loss, offboard_loss
    assert "hold" not in _mode_events(d, t_wall)
    assert st["controlling"], st
    assert st["failsafe"] is None, st
    assert st["flight_mode"] == "OFFBOARD", st
    assert max(errors) < 0.08, errors
    links = d.sitl_state()
    assert links["flight_mode"] == "offboard"


def test_faults_long_mocap_dropout_failsafe(flight: FaultFlight) -> None:
    """A 1 s mocap dropout: stale-mocap failsafe (offboard stop → hold), logged and on the
    status API; no setpoint computed from stale data (none while no pose arrived)."""
    d = _hovering_in_offboard(flight.d)
    t_wall = time.time()
    d.fault({"fault": "mocap_dropout", "duration_s": 1.0})
    assert _wait(lambda: d.sitl_state()["flight_mode"] == "hold", 4.0)
    st = d.status()
    assert st["failsafe"] == "stale_mocap", st
    assert not st["controlling"], st
    assert "hold" in _mode_events(d, t_wall)
    # The daemon gave up here, so it handed its offboard mode back itself: DO_SET_MODE hold.
    sent = [e["params"][1:3] for e in _api_mode_commands(d, t_wall)]
    assert sent == [[4.0, 3.0]], sent
    assert st["mode_owned"], st
    time.sleep(1.0)  # mocap is back: the daemon must not resume on its own
    assert d.sitl_state()["flight_mode"] == "hold"
    assert not d.status()["controlling"]
    _takeoff(d)  # the hold is the daemon's: re-enter offboard from the air


def test_faults_link_cut_3s(flight: FaultFlight) -> None:
    """A 3 s MAVLink cut: the daemon stops commanding (``link_lost``); the autopilot's own
    offboard-loss failsafe holds the vehicle; when the link is back the daemon sends no mode
    command, does not resume offboard, and a ``takeoff`` in the air does not take control back
    (the hold is the autopilot's choice)."""
    d = _hovering_in_offboard(flight.d)
    t_wall = time.time()
    d.fault({"fault": "link_cut", "duration_s": 3.0})
    assert _wait(
        lambda: any(
            e.get("kind") == "offboard_loss_failsafe" and e["wall_t_s"] >= t_wall
            for e in d.sitl.read_events()
        ),
        4.0,
    )
    # MAVSDK declares the link lost 3 s after the last heartbeat, then it comes back.
    assert _wait(lambda: not d.status()["link_up"], 5.0), "link loss not noticed"
    assert _wait(lambda: d.status()["link_up"], 12.0), "link not back"
    time.sleep(2.0)  # link back for 2 s
    st = d.status()
    assert not st["controlling"], st
    assert st["failsafe"] == "link_lost", st
    assert st["mode_owned"] is False, st
    assert st["mode_overridden_by"] == "HOLD", st
    assert d.sitl_state()["flight_mode"] == "hold"
    assert "offboard" not in _mode_events(d, t_wall + 0.5), "offboard resumed"
    assert _api_mode_commands(d, t_wall) == [], "the daemon commanded a mode"
    rc, r = d.mission("takeoff", "1.0", timeout_s=30)
    assert rc == 1, r
    assert r["code"] == "not_offboard", r
    assert d.sitl_state()["flight_mode"] == "hold"
    assert _api_mode_commands(d, t_wall) == [], "takeoff in the air took control back"
    # The operator's explicit take_control does take it from the autopilot's HOLD.
    rc, r = d.mission("takeoff", "1.0", "--take-control", timeout_s=60)
    assert rc == 0, r
    st = d.status()
    assert st["controlling"], st
    assert st["flight_mode"] == "OFFBOARD", st


def test_faults_watchdog_stall(flight: FaultFlight) -> None:
    """A 1.5 s hung event loop (debug hook, blocking): WATCHDOG=1 pings stop while stalled
    and resume after (under systemd, WatchdogSec would restart the daemon). No setpoint
    reaches the autopilot meanwhile (nothing re-sends them), so its offboard-loss failsafe
    (COM_OF_LOSS_T 1 s) fires during the stall and holds; after it the daemon does not resume
    (``loop_stalled``) and sends no mode command."""
    d = _hovering_in_offboard(flight.d)
    t_wall = time.time()
    r = d.query("debug_stall", {"v": 1, "cmd": "debug_stall", "duration_s": 1.5})
    assert r["accepted"], r
    t0 = time.monotonic()
    time.sleep(3.0)
    pings = flight.notify.times("WATCHDOG=1")
    during = [t for t in pings if t0 + 0.6 < t < t0 + 1.4]
    after = [t for t in pings if t > t0 + 1.6]
    assert not during, (during, t0)
    assert after, "pings did not resume"
    assert [t for t in pings if t < t0], "no pings before the stall"
    fired = [
        e["wall_t_s"] - t_wall
        for e in d.sitl.read_events()
        if e.get("kind") == "offboard_loss_failsafe" and e["wall_t_s"] >= t_wall
    ]
    assert fired, "the autopilot's offboard-loss failsafe did not fire"
    assert fired[0] < 1.5, fired  # COM_OF_LOSS_T 1 s after the last setpoint, in the stall
    state = d.sitl_state()
    assert state["flight_mode"] == "hold"
    assert -state["position_ned_m"][2] > 0.5, state["position_ned_m"]
    st = d.status()
    assert not st["controlling"], st
    assert st["failsafe"] == "loop_stalled", st
    assert _api_mode_commands(d, t_wall) == [], "the daemon commanded a mode"


def test_faults_sigterm_mid_hover(flight: FaultFlight) -> None:
    """SIGTERM while hovering in offboard: STOPPING=1, control handed back (hold), exit 0
    within 2 s; the log is finished and holds every failsafe of this module, and every
    setpoint was computed from a pose that had just arrived."""
    d = _hovering_in_offboard(flight.d)
    t_wall = time.time()
    dt_s = d.sigterm()
    assert dt_s <= 2.0, dt_s
    assert d.process.returncode == 0
    assert flight.notify.times("STOPPING=1")
    assert _wait(lambda: d.sitl_state()["flight_mode"] == "hold", 2.0)
    assert "hold" in _mode_events(d, t_wall)
    lg = d.log()
    assert not lg.truncated
    events = [m for _, m in lg["/event"]]
    reasons = [e.get("reason") for e in events if e["kind"] == "failsafe"]
    assert "stale_mocap" in reasons, reasons
    assert any(e["kind"] == "mode" and e.get("action") == "handback" for e in events)
    pose_t = {round(m["t_s"], 9) for _, m in lg["/pose"]}
    sp_t = [round(m["t_s"], 9) for _, m in lg["/setpoint"]]
    assert sp_t
    assert all(t in pose_t for t in sp_t)
    # No setpoint during the stale-mocap window: between the failsafe and the next takeoff.
    fs = next(e for e in events if e["kind"] == "failsafe" and e["reason"] == "stale_mocap")
    resumed = min(
        e["t_s"]
        for e in events
        if e["kind"] == "mode" and e.get("action") == "engage" and e["t_s"] > fs["t_s"]
    )
    assert not [t for t in sp_t if fs["t_s"] < t < resumed]
