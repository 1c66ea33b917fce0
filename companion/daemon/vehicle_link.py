"""The MAVLink link to the autopilot, through MAVSDK 4.1's asyncio API.

:class:`VehicleLink` is an async context manager: it connects as a companion computer, waits
for the autopilot, detects its flavour (PX4 or ArduPilot), reads the hover thrust parameter and
keeps :attr:`VehicleLink.state` current: a supervisor task runs a TaskGroup of named loops for
the state that changes rarely (armed, flight mode, landed state) and the link monitor, and the
streams that arrive at 20–50 Hz (attitude, position and velocity, the autopilot's
ATTITUDE_TARGET) are folded into the state by callbacks on MAVSDK's own thread. Those would
otherwise cost the event loop a wake-up and two scheduling rounds per message (MAVSDK's asyncio
generators hand every message over with ``call_soon_threadsafe``), about 150 a second on PX4's
API link, for values the daemon only samples (the 20 Hz ``/telemetry`` log, the engage thrust).
The callbacks update the state under a lock, so :meth:`VehicleState.to_log` never sees half an
update.

Hot path: setpoints go out as raw MAVLink (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED)
through ``mavlink_direct``'s synchronous ``send_message``, on the event loop (the ctypes call
packs and sends the datagram; the asyncio wrappers would add an executor round trip,
≈ 70 µs). The JSON fields name only what is set (fields left out are zero: no body rates,
``time_boot_ms`` 0, which PX4 does not use for offboard setpoints). Never through MAVSDK's
offboard plugin: it re-sends the last setpoint at 20 Hz on its own thread, so a hung event loop
would keep feeding the autopilot's offboard-loss timer. Sent this way, a setpoint leaves only
from a control step: when the control loop stops, the stream stops, and the autopilot's own
offboard-loss failsafe (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT) takes over, with or without
systemd. Offboard (GUIDED) is entered with a raw MAV_CMD_DO_SET_MODE for the same reason
(MAVSDK's ``offboard.start`` needs, and starts, the plugin's re-sending). Cost, measured with
``benchmarks/bench_mavsdk_send.py`` in a tight loop: 8.5 µs median per setpoint (quaternion,
JSON, send) against 2.1 µs for the plugin's ``set_attitude``. Everything that waits for an ack
(arm, takeoff, the offboard switch, hold, land, the release) goes through the asyncio API.

Mode authority: every mode command (:meth:`VehicleLink.takeoff`, :meth:`start_offboard`,
:meth:`hold`, :meth:`land`) is announced to :attr:`VehicleLink.authority`
(:class:`~companion.daemon.authority.ModeAuthority`) before it is sent, and every flight mode
the autopilot reports is shown to it, so the daemon knows when a mode it did not command
(a failsafe, the pilot) has taken over.

Preflight parameters: at connect the link reads the autopilot parameters that
:func:`companion.daemon.preflight.required_params` names for the detected autopilot and this
config into :attr:`VehicleLink.params` (unreadable ones are left out, their errors in
:attr:`VehicleLink.params_unread`); :meth:`VehicleLink.check_connect` runs the preflight rules
on them.

Vision: :meth:`VehicleLink.send_vision` forwards a pose as VISION_POSITION_ESTIMATE with the
covariance of ``mocap.position_noise_m`` / ``mocap.attitude_noise_rad`` and the pose's capture
time. MAVSDK reads ``time_usec`` as Unix-epoch microseconds (the ``Pose.t_us`` convention) and,
with timesync enabled (done at connect), moves it into the autopilot's time base; PX4's EKF2
then fuses the pose at its capture time (``timestamp_sample``) rather than at arrival.

Payload release goes through ``mavlink_direct.send_command`` with a raw COMMAND_LONG
(DO_GRIPPER, DO_SET_ACTUATOR or DO_SET_SERVO), never the Gripper plugin (4.1 mishandles the
IN_PROGRESS ack).

Bumpless offboard entry: PX4 (and the SITL) stream ATTITUDE_TARGET with the collective thrust
the autopilot is commanding. :attr:`VehicleLink.autopilot_thrust` follows it (through a
``mavlink_direct`` subscription by message name), so the daemon can start its altitude
integrator from the thrust that actually holds the vehicle rather than from MPC_THR_HOVER
(which is off by the payload's share). :meth:`VehicleLink.commanded_thrust` returns it while it
is fresh.

Timing hook: with the environment variable :data:`SEND_TRACE_ENV` set to a path, the link
records the monotonic time (s) at which each setpoint send returned and writes them there as
float64 when it closes (``companion bench`` uses it to separate the daemon's own time from the
transport's); unset, the hot path only tests that the recorder is absent.

Lost link: MAVSDK reports a system disconnected after 3 s without heartbeats. The link monitor
then clears :attr:`VehicleLink.link_up` (the daemon stops commanding) and re-adds the
connection with capped, jittered exponential backoff until the system is back. Control is
never resumed on a reconnect (:mod:`companion.daemon.failsafe`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import random
import threading
import time
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from companion.config import CompanionConfig
from companion.daemon import preflight
from companion.daemon.authority import ModeAuthority
from companion.errors import VehicleLinkError
from companion.tasks import AsyncResource, cancel_and_wait
from companion.wire.frames import pose_to_ned, quat_from_euler
from companion.wire.pose import Pose

__all__ = [
    "SEND_TRACE_ENV",
    "ModeCommandError",
    "VehicleLink",
    "VehicleState",
    "backoff_delays",
    "pose_covariance",
]

log = logging.getLogger(__name__)

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_SET_SERVO = 183
MAV_CMD_DO_SET_ACTUATOR = 187
MAV_CMD_DO_GRIPPER = 211
GRIPPER_ACTION_RELEASE = 0
MAV_RESULT_ACCEPTED = 0
GUID_OPTIONS_THRUST = 8  # ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
#: DO_SET_MODE custom mode (param2, param3) of offboard: PX4 main mode 6; ArduCopter GUIDED 4.
OFFBOARD_CUSTOM_MODE = {"px4": (6.0, 0.0), "ardupilot": (4.0, 0.0)}
#: SET_ATTITUDE_TARGET type_mask: body rates ignored (attitude and thrust only).
_ATT_TYPE_MASK = 0b111
#: SET_POSITION_TARGET_LOCAL_NED type_mask: velocity, acceleration and yaw rate ignored.
_POS_TYPE_MASK = 8 | 16 | 32 | 64 | 128 | 256 | 2048
_MAV_FRAME_LOCAL_NED = 1
_DEG = math.pi / 180.0
#: Environment variable: file for the setpoint send times (see the module docstring).
SEND_TRACE_ENV = "COMPANION_SEND_TRACE"
_SEND_TRACE_MAX = 1_000_000  # 2.8 h at 100 Hz, 8 MB


@dataclass(slots=True)
class VehicleState:
    """Latest telemetry (NED, metres, degrees) and link status; ``t_s`` monotonic."""

    t_s: float = 0.0
    connected: bool = False
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed_state: str = "UNKNOWN"
    x_ned_m: float = math.nan
    y_ned_m: float = math.nan
    z_ned_m: float = math.nan
    vz_ned_m_s: float = math.nan
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    yaw_deg: float = math.nan
    #: Held by whoever writes several fields at once from another thread.
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def to_log(self) -> dict[str, Any]:
        """The ``/telemetry`` fields (all but ``connected``), read under :attr:`lock`."""
        with self.lock:
            return {
                "t_s": self.t_s,
                "armed": self.armed,
                "flight_mode": self.flight_mode,
                "landed_state": self.landed_state,
                "x_ned_m": self.x_ned_m,
                "y_ned_m": self.y_ned_m,
                "z_ned_m": self.z_ned_m,
                "vz_ned_m_s": self.vz_ned_m_s,
                "roll_deg": self.roll_deg,
                "pitch_deg": self.pitch_deg,
                "yaw_deg": self.yaw_deg,
            }


def backoff_delays(
    initial_s: float, max_s: float, jitter: float, rng: random.Random | None = None
) -> Iterator[float]:
    """Capped exponential backoff with multiplicative jitter in ``[1 − jitter, 1 + jitter]``.

    >>> d = backoff_delays(0.5, 4.0, 0.0)
    >>> [next(d) for _ in range(5)]
    [0.5, 1.0, 2.0, 4.0, 4.0]
    """
    r = rng or random.Random()
    delay = initial_s
    while True:
        yield min(max_s, delay) * (1.0 + jitter * (2.0 * r.random() - 1.0))
        delay = min(max_s, delay * 2.0)


def pose_covariance(position_noise_m: float, attitude_noise_rad: float) -> list[float]:
    """The 21-value upper triangle (row-major) of the 6×6 pose covariance of x, y, z, roll,
    pitch, yaw for independent errors of 1-σ ``position_noise_m`` (m) and
    ``attitude_noise_rad`` (rad): the form of MAVLink's ``covariance`` field and of MAVSDK's
    ``Covariance``. The diagonal sits at indices 0, 6, 11, 15, 18, 20 (what PX4 reads).

    >>> c = pose_covariance(0.01, 0.1)
    >>> len(c), [round(c[i], 6) for i in (0, 6, 11, 15, 18, 20)], sum(v != 0.0 for v in c)
    (21, [0.0001, 0.0001, 0.0001, 0.01, 0.01, 0.01], 6)
    """
    variances = [position_noise_m**2] * 3 + [attitude_noise_rad**2] * 3
    return [variances[row] if col == row else 0.0 for row in range(6) for col in range(row, 6)]


class ModeCommandError(RuntimeError):
    """The autopilot refused a mode command (or never acknowledged it)."""


class VehicleLink(AsyncResource):
    """Async context manager owning the MAVSDK instance and the telemetry loops."""

    def __init__(self, *, config: CompanionConfig) -> None:
        self._cfg = config
        self.state = VehicleState()
        self.autopilot = "unknown"
        self.hover_thrust = config.vehicle.fallback_hover_thrust
        self.hover_thrust_source = "config"
        self.link_up = False
        self.reconnects = 0
        self.setpoints_sent = 0
        self.setpoints_skipped = 0
        self.vision_sent = 0
        #: Poses forwarded with their forwarding time because their capture time was more
        #: than ``mocap.max_capture_skew_s`` off the companion's clock.
        self.vision_restamped = 0
        #: Preflight parameters read at connect (name → value) and those that failed (→ why).
        self.params: dict[str, float] = {}
        self.params_unread: dict[str, str] = {}
        #: Collective thrust (0..1) of the autopilot's last ATTITUDE_TARGET and when it came.
        self.autopilot_thrust: float | None = None
        self.autopilot_thrust_t_s = -math.inf
        self.link_changed = asyncio.Event()
        #: Whether the autopilot's flight mode is the daemon's (see the module docstring).
        self.authority = ModeAuthority()
        self._mavsdk: Mavsdk | None = None
        self._handle: Any = None
        self._system: System | None = None
        self._sysid = 1
        self._supervisor: asyncio.Task[None] | None = None
        self._mocap_sync: Any = None
        self._direct_sync: Any = None
        self._sp_att = MavlinkMessage(message_name="SET_ATTITUDE_TARGET")
        self._sp_pos = MavlinkMessage(message_name="SET_POSITION_TARGET_LOCAL_NED")
        mc = config.mocap
        self._cov = Covariance(pose_covariance(mc.position_noise_m, mc.attitude_noise_rad))
        self._max_skew_us = round(mc.max_capture_skew_s * 1e6)
        #: (unsubscribe function, handle) of the callbacks on MAVSDK's thread.
        self._stream_subscriptions: list[tuple[Callable[[Any], None], Any]] = []
        trace = os.environ.get(SEND_TRACE_ENV)
        self._send_trace_path = trace or None
        self._send_trace: array[float] | None = array("d") if trace else None

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> VehicleLink:
        vc = self._cfg.vehicle
        conf = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(conf)
        try:
            self._handle = await self._mavsdk.add_any_connection(vc.mavlink_url)
            system = await self._mavsdk.first_autopilot(timeout_s=vc.connect_timeout_s)
            if system is None:
                raise VehicleLinkError(
                    f"no autopilot on {vc.mavlink_url} within {vc.connect_timeout_s:g} s"
                )
            self._system = system
            self._sysid = int(await system.get_system_id())
            # TIMESYNC with the autopilot: MAVSDK then maps the vision capture times into the
            # autopilot's clock and answers PX4's own TIMESYNC requests.
            await system.enable_timesync()
            self.telemetry = TelemetryAsync(system)
            self.action = ActionAsync(system)
            self.mocap = MocapAsync(system)
            self.param = ParamAsync(system)
            self.direct = MavlinkDirectAsync(system)
            # The synchronous ctypes plugins behind the asyncio wrappers: non-blocking sends.
            self._direct_sync = self.direct._plugin
            self._mocap_sync = self.mocap._plugin
            for msg in (self._sp_att, self._sp_pos):
                msg.target_system_id, msg.target_component_id = self._sysid, 1
            self.link_up = self.state.connected = True
            await self._detect_autopilot(system)
            await self._read_hover_thrust()
            if self._cfg.control.mode == "thrust" and self.autopilot == "ardupilot":
                await self._enable_ardupilot_thrust()
            await self._read_preflight_params()
        except BaseException:
            self._mavsdk.destroy()
            raise
        self._subscribe_streams()
        self._supervisor = asyncio.create_task(self._supervise(), name="vehicle_link")
        try:  # the first telemetry, so that the state is known when the daemon reports ready
            async with asyncio.timeout(5.0):
                while "UNKNOWN" in (self.state.flight_mode, self.state.landed_state):  # noqa: ASYNC110
                    await asyncio.sleep(0.02)
        except TimeoutError:
            log.warning("no flight mode / landed state telemetry within 5 s")
        log.info(
            "connected to %s autopilot (system %d) on %s, hover thrust %.3f (%s)",
            self.autopilot,
            self._sysid,
            vc.mavlink_url,
            self.hover_thrust,
            self.hover_thrust_source,
        )
        return self

    async def aclose(self) -> None:
        try:
            await cancel_and_wait(self._supervisor)
        except Exception:
            log.exception("vehicle link supervisor failed")
        self._unsubscribe_streams()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._write_send_trace()

    def _write_send_trace(self) -> None:
        if self._send_trace is None or self._send_trace_path is None:
            return
        try:
            with open(self._send_trace_path, "wb") as f:  # once, at shutdown
                self._send_trace.tofile(f)
        except OSError as exc:
            log.warning("cannot write the send trace %s: %s", self._send_trace_path, exc)

    def _trace_send(self) -> None:
        trace = self._send_trace
        if trace is not None and len(trace) < _SEND_TRACE_MAX:
            trace.append(time.monotonic())

    async def _detect_autopilot(self, system: System) -> None:
        forced = self._cfg.vehicle.autopilot
        if forced != "auto":
            self.autopilot = forced
            return
        for _ in range(20):
            kind = await system.autopilot_type()
            if kind == Autopilot.PX4:
                self.autopilot = "px4"
                return
            if kind == Autopilot.ARDUPILOT:
                self.autopilot = "ardupilot"
                return
            await asyncio.sleep(0.1)
        log.warning("autopilot type unknown; assuming PX4")
        self.autopilot = "px4"

    async def _read_hover_thrust(self) -> None:
        name = "MPC_THR_HOVER" if self.autopilot == "px4" else "MOT_THST_HOVER"
        try:
            async with asyncio.timeout(5.0):
                value = float(await self.param.get_param_float(name))
        except Exception as exc:
            log.warning(
                "cannot read %s (%s); using hover thrust %.3f", name, exc, self.hover_thrust
            )
            return
        if 0.0 < value < 1.0:
            self.hover_thrust = value
            self.hover_thrust_source = name
        else:
            log.warning("%s = %r is not a hover thrust; using %.3f", name, value, self.hover_thrust)

    async def _read_param(self, spec: preflight.ParamSpec) -> float:
        """One parameter by its MAVLink type, trying the other type if MAVSDK says the
        autopilot stores it differently."""
        getters = (self.param.get_param_int, self.param.get_param_float)
        first, second = getters if spec.is_int else getters[::-1]
        try:
            return float(await first(spec.name))
        except ParamError as exc:
            if exc.result != ParamResult.WRONG_TYPE:
                raise
        return float(await second(spec.name))

    async def _read_preflight_params(self) -> None:
        """Read what the preflight rules need; a parameter that cannot be read (absent from
        this firmware: MAVSDK gives up after 3 s) is left out and its error kept."""
        for spec in preflight.required_params(self.autopilot, self._cfg):
            try:
                async with asyncio.timeout(5.0):
                    self.params[spec.name] = await self._read_param(spec)
            except Exception as exc:
                self.params_unread[spec.name] = str(exc) or type(exc).__name__
                log.warning("cannot read autopilot parameter %s: %s", spec.name, exc)
        log.info("preflight parameters: %s", self.params)

    def check_connect(self) -> list[preflight.Finding]:
        """The connect-time preflight findings for this autopilot, its parameters as read at
        connect and the daemon's config (:func:`companion.daemon.preflight.check_connect`)."""
        return preflight.check_connect(
            autopilot=self.autopilot, params=self.params, config=self._cfg
        )

    async def _enable_ardupilot_thrust(self) -> None:
        try:
            opts = int(await self.param.get_param_int("GUID_OPTIONS"))
            if not opts & GUID_OPTIONS_THRUST:
                await self.param.set_param_int("GUID_OPTIONS", opts | GUID_OPTIONS_THRUST)
        except Exception as exc:
            raise VehicleLinkError(f"cannot set ArduPilot GUID_OPTIONS for thrust: {exc}") from exc

    # ------------------------------------------------------------------ loops
    async def _supervise(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._armed_loop(), name="armed_loop")
            tg.create_task(self._flight_mode_loop(), name="flight_mode_loop")
            tg.create_task(self._landed_loop(), name="landed_state_loop")
            tg.create_task(self._link_loop(), name="link_loop")

    async def _armed_loop(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            self.state.armed = bool(armed)

    async def _flight_mode_loop(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            if mode.name != self.state.flight_mode:
                log.info("flight mode %s -> %s", self.state.flight_mode, mode.name)
            self.state.flight_mode = mode.name
            self.authority.observe(mode.name)

    async def _landed_loop(self) -> None:
        async for ls in self.telemetry.subscribe_landed_state():
            self.state.landed_state = ls.name

    # ------------------------------------------------------------------ streams (MAVSDK thread)
    def _subscribe_streams(self) -> None:
        tel, direct = self.telemetry._plugin, self.direct._plugin
        self._stream_subscriptions = [
            (tel.unsubscribe_attitude_euler, tel.subscribe_attitude_euler(self._on_attitude)),
            (
                tel.unsubscribe_position_velocity_ned,
                tel.subscribe_position_velocity_ned(self._on_position),
            ),
            (
                direct.unsubscribe_message,
                direct.subscribe_message("ATTITUDE_TARGET", self._on_attitude_target),
            ),
        ]

    def _unsubscribe_streams(self) -> None:
        for unsubscribe, handle in self._stream_subscriptions:
            try:
                unsubscribe(handle)
            except Exception:  # the plugin may already be gone
                log.debug("unsubscribing a telemetry stream failed", exc_info=True)
        self._stream_subscriptions = []

    def _on_attitude(self, e: Any, _user_data: Any) -> None:
        s = self.state
        with s.lock:
            s.roll_deg, s.pitch_deg, s.yaw_deg = e.roll_deg, e.pitch_deg, e.yaw_deg

    def _on_position(self, pv: Any, _user_data: Any) -> None:
        p, v, s = pv.position, pv.velocity, self.state
        t_s = time.monotonic()
        with s.lock:
            s.t_s = t_s
            s.x_ned_m, s.y_ned_m = p.north_m, p.east_m
            s.z_ned_m, s.vz_ned_m_s = p.down_m, v.down_m_s

    def _on_attitude_target(self, msg: MavlinkMessage, _user_data: Any) -> None:
        try:
            thrust = float(json.loads(msg.fields_json)["thrust"])
        except (ValueError, KeyError, TypeError):
            return
        if math.isfinite(thrust) and 0.0 <= thrust <= 1.0:
            # The time first: a reader that sees the new thrust also sees a fresh time.
            self.autopilot_thrust_t_s = time.monotonic()
            self.autopilot_thrust = thrust

    def autopilot_z_ned_m(self, max_age_s: float = 0.5) -> float:
        """The autopilot's local-position z (NED, metres) if reported within ``max_age_s``
        seconds, else NaN (for :func:`companion.daemon.preflight.check_offboard_entry`)."""
        if time.monotonic() - self.state.t_s > max_age_s:
            return math.nan
        return self.state.z_ned_m

    def commanded_thrust(self, max_age_s: float = 0.5) -> float | None:
        """The autopilot's commanded collective thrust (0..1) if reported within
        ``max_age_s`` seconds, else ``None``."""
        if time.monotonic() - self.autopilot_thrust_t_s > max_age_s:
            return None
        return self.autopilot_thrust

    async def _link_loop(self) -> None:
        assert self._system is not None
        fs = self._cfg.failsafe
        async for connected in self._system.is_connected_state():
            if connected or not self.link_up:
                continue
            self.link_up = self.state.connected = False
            self.link_changed.set()
            log.warning("MAVLink link lost; commanding stopped, reconnecting")
            for delay in backoff_delays(
                fs.reconnect_initial_s, fs.reconnect_max_s, fs.reconnect_jitter
            ):
                await asyncio.sleep(delay)
                if await self._system.is_connected():
                    break
                await self._readd_connection()
            self.reconnects += 1
            self.link_up = self.state.connected = True
            self.link_changed.set()
            log.warning("MAVLink link back (reconnect %d)", self.reconnects)

    async def _readd_connection(self) -> None:
        assert self._mavsdk is not None
        url = self._cfg.vehicle.mavlink_url
        if url.startswith("udpin://"):
            return  # a UDP listener needs no reconnect: the autopilot's packets come back
        try:
            if self._handle is not None:
                await self._mavsdk.remove_connection(self._handle)
            self._handle = await self._mavsdk.add_any_connection(url)
        except Exception as exc:
            self._handle = None
            log.info("re-adding %s failed: %s", url, exc)

    # ------------------------------------------------------------------ hot path (sync)
    def send_attitude(
        self, *, roll_deg: float, pitch_deg: float, yaw_deg: float, thrust: float
    ) -> bool:
        """Send one SET_ATTITUDE_TARGET (non-blocking, never re-sent); False if the link is
        down."""
        if not self.link_up:
            self.setpoints_skipped += 1
            return False
        w, x, y, z = quat_from_euler(roll_deg * _DEG, pitch_deg * _DEG, yaw_deg * _DEG)
        msg = self._sp_att
        msg.fields_json = (
            f'{{"target_system":{self._sysid},"target_component":1,"type_mask":{_ATT_TYPE_MASK},'
            f'"q":[{w!r},{x!r},{y!r},{z!r}],"thrust":{float(thrust)!r}}}'
        )
        self._direct_sync.send_message(msg)
        if self._send_trace is not None:
            self._trace_send()
        self.setpoints_sent += 1
        return True

    def send_position_ned(
        self, *, north_m: float, east_m: float, down_m: float, yaw_deg: float
    ) -> bool:
        """Send one SET_POSITION_TARGET_LOCAL_NED (position and yaw; non-blocking, never
        re-sent); False if the link is down."""
        if not self.link_up:
            self.setpoints_skipped += 1
            return False
        msg = self._sp_pos
        msg.fields_json = (
            f'{{"target_system":{self._sysid},"target_component":1,'
            f'"coordinate_frame":{_MAV_FRAME_LOCAL_NED},"type_mask":{_POS_TYPE_MASK},'
            f'"x":{float(north_m)!r},"y":{float(east_m)!r},"z":{float(down_m)!r},'
            f'"yaw":{yaw_deg * _DEG!r}}}'
        )
        self._direct_sync.send_message(msg)
        if self._send_trace is not None:
            self._trace_send()
        self.setpoints_sent += 1
        return True

    def vision_time_us(self, pose: Pose, now_us: int | None = None) -> int:
        """The ``time_usec`` (Unix epoch, µs) to forward ``pose`` with: its capture time, or
        ``now_us`` (default: the clock now) when the capture time is more than
        ``mocap.max_capture_skew_s`` away from it (mocap host clock not synchronised)."""
        now = time.time_ns() // 1000 if now_us is None else now_us
        if abs(now - pose.t_us) <= self._max_skew_us:
            return pose.t_us
        if self.vision_restamped % 1000 == 0:
            log.warning(
                "mocap capture time %+.3f s off the companion's clock: forwarding vision with "
                "arrival time (synchronise the mocap host's clock)",
                (pose.t_us - now) / 1e6,
            )
        self.vision_restamped += 1
        return now

    def send_vision(self, pose: Pose) -> None:
        """Forward a mocap pose as VISION_POSITION_ESTIMATE (NED, with the configured noise
        covariance and the capture time); nothing if ``mocap.forward_vision`` is off."""
        if not self.link_up or not self._cfg.mocap.forward_vision:
            return
        n, e, d, roll, pitch, yaw = pose_to_ned(pose)
        est = VisionPositionEstimate(
            self.vision_time_us(pose),
            PositionBody(n, e, d),
            AngleBody(roll, pitch, yaw),
            self._cov,
        )
        try:
            self._mocap_sync.set_vision_position_estimate(est)
            self.vision_sent += 1
        except Exception as exc:  # a failed forward must never stop the control loop
            log.debug("vision forward failed: %s", exc)

    # ------------------------------------------------------------------ commands (acked)
    async def arm(self) -> None:
        await self.action.arm()

    async def _mode_command(self, mode: str, send: Callable[[], Any]) -> None:
        """Announce ``mode`` to :attr:`authority`, then send it (``send()`` awaits the ack);
        a failure gives the authority back what it had and is re-raised."""
        previous = self.authority.commanded
        self.authority.command(mode)
        try:
            await send()
        except BaseException:
            self.authority.refused(previous)
            raise

    async def takeoff(self, alt_m: float) -> None:
        await self.action.set_takeoff_altitude(float(alt_m))
        await self._mode_command("TAKEOFF", self.action.takeoff)

    async def start_offboard(self) -> None:
        """Enter offboard (GUIDED on ArduPilot) with a raw DO_SET_MODE; setpoints must already
        be streaming. Raises :class:`ModeCommandError` if the autopilot refuses it."""
        main, sub = OFFBOARD_CUSTOM_MODE.get(self.autopilot, OFFBOARD_CUSTOM_MODE["px4"])
        fields: dict[str, Any] = {
            "target_system": self._sysid,
            "target_component": 1,
            "command": MAV_CMD_DO_SET_MODE,
            "confirmation": 0,
            "param1": float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            "param2": main,
            "param3": sub,
            "param4": 0.0,
            "param5": 0.0,
            "param6": 0.0,
            "param7": 0.0,
        }
        command = MavlinkMessage(
            message_name="COMMAND_LONG",
            system_id=0,
            component_id=0,
            target_system_id=self._sysid,
            target_component_id=1,
            fields_json=json.dumps(fields),
        )

        async def send() -> None:
            async with asyncio.timeout(5.0):
                ack = await self.direct.send_command(command)
            result = json.loads(ack.fields_json).get("result") if ack.fields_json else None
            if result != MAV_RESULT_ACCEPTED:
                raise ModeCommandError(f"offboard refused by the autopilot (result {result})")

        await self._mode_command("OFFBOARD", send)

    async def hold(self) -> None:
        """Hand control to the autopilot's position hold (PX4 Hold, ArduPilot Loiter). Only
        for a handback of a mode the daemon commanded: the caller checks :attr:`authority`."""
        await self._mode_command("HOLD", self.action.hold)

    async def land(self) -> None:
        await self._mode_command("LAND", self.action.land)

    def _release_fields(self) -> dict[str, Any]:
        rc = self._cfg.payload.release
        params = [0.0] * 7
        if rc.method == "gripper":
            command = MAV_CMD_DO_GRIPPER
            params[0], params[1] = float(rc.gripper_instance), float(GRIPPER_ACTION_RELEASE)
        elif rc.method == "actuator":
            command = MAV_CMD_DO_SET_ACTUATOR
            params = [math.nan] * 6 + [0.0]
            params[rc.actuator_index - 1] = rc.actuator_value
        else:
            command = MAV_CMD_DO_SET_SERVO
            params[0], params[1] = float(rc.servo_instance), float(rc.servo_pwm)
        fields: dict[str, Any] = {
            "target_system": self._sysid,
            "target_component": 1,
            "command": command,
            "confirmation": 0,
        }
        for i, p in enumerate(params):
            fields[f"param{i + 1}"] = p
        return fields

    def release_command(self) -> MavlinkMessage:
        """The COMMAND_LONG that releases the payload (per ``payload.release``)."""
        return MavlinkMessage(
            message_name="COMMAND_LONG",
            system_id=0,
            component_id=0,
            target_system_id=self._sysid,
            target_component_id=1,
            fields_json=json.dumps(self._release_fields()),
        )

    async def send_release(self, command: MavlinkMessage) -> dict[str, Any]:
        """Send the release and wait for the final COMMAND_ACK; returns the ack fields."""
        async with asyncio.timeout(self._cfg.payload.release.ack_timeout_s + 2.0):
            ack = await self.direct.send_command(command)
        try:
            fields: dict[str, Any] = json.loads(ack.fields_json) if ack.fields_json else {}
        except ValueError:
            fields = {"raw": ack.fields_json}
        return fields
