"""MAVLink endpoint of the real-time SITL: makes a :class:`sitl.vehicle.SimVehicle` look like PX4
(or ArduCopter) SITL on UDP.

Like PX4 SITL, each link binds its own local UDP port on 127.0.0.1 (ephemeral) and *sends* to
the client's port — API link 127.0.0.1:14540, GCS link 127.0.0.1:14550 by default — and reads
the client's replies on the same socket. MAVSDK therefore connects with
``udpin://127.0.0.1:14540`` and pymavlink with ``udpin:127.0.0.1:14540``. Everything goes out
as MAVLink 2 from system ``sysid``, component 1 (MAVSDK ignores an autopilot on any other
component).

Messages sent (stream rates in Hz, API/GCS link; SET_MESSAGE_INTERVAL changes them per link):
HEARTBEAT 1/1, SYS_STATUS 2/1, EXTENDED_SYS_STATE 5/1, LOCAL_POSITION_NED 50/10,
ATTITUDE_QUATERNION 50/10, ATTITUDE 20/10, GLOBAL_POSITION_INT 10/5, HOME_POSITION 0.5/0.5,
ATTITUDE_TARGET 50/10 (attitude and the collective thrust being commanded, as PX4 streams it);
AUTOPILOT_VERSION and MESSAGE_INTERVAL on request; COMMAND_ACK, PARAM_VALUE, TIMESYNC replies.

Messages handled: COMMAND_LONG and COMMAND_INT (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES here; every other command goes to
``SimVehicle.handle_command_long``, whose result is acked — deferred results such as DO_GRIPPER's
ACCEPTED after IN_PROGRESS come from ``pop_command_acks`` and go to the link that sent the
command), PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (PX4: byte-wise INT32 encoding,
ArduPilot: C-cast), SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, VISION_POSITION_ESTIMATE,
ODOMETRY, TIMESYNC. Messages addressed to another system are ignored. A command the vehicle
raises on is acked MAV_RESULT_FAILED and logged; the endpoint never dies on input.

What MAVSDK 4.1 needed or did that was not obvious (checked against the installed 4.1.0; see
also ``/work/shared/notes/mavlink-facts.md``):

- Health: SYS_STATUS reports gyro, accel, mag, GPS and PRE-ARM-CHECK present, enabled and
  healthy. The GPS bit gives ``is_global_position_ok`` (tried: without it that flag stays
  false while ``is_local_position_ok`` is still true from LOCAL_POSITION_NED), the pre-arm bit
  ``is_armable``, HOME_POSITION ``is_home_position_ok``.
- On connect it sends REQUEST_MESSAGE for HOME_POSITION and AUTOPILOT_VERSION with NaN in every
  unused param, and SET_MESSAGE_INTERVAL for the streams its telemetry plugin uses.
- PX4: ``action.set_takeoff_altitude`` is a PARAM_SET of MIS_TAKEOFF_ALT (REAL32) and
  ``action.takeoff`` a NAV_TAKEOFF with *all seven params NaN*. ArduPilot: takeoff altitude is
  kept in MAVSDK; ``action.takeoff`` sends DO_SET_MODE(1, 4 = GUIDED) and then NAV_TAKEOFF
  with param7 = altitude and 0 elsewhere. ``offboard.start`` on ArduPilot is GUIDED as well.
- Parameter values must use the flavour's encoding (PX4: INT32 bits in the float field;
  ArduPilot: C cast), or MAVSDK's ``get_param_int`` returns garbage.
- ``offboard.set_attitude`` takes ``Attitude(..., thrust_value=)`` (not ``thrust``).
- The endpoint resets pymavlink's parser at every datagram: its stream parser otherwise lets
  one truncated datagram swallow the next, good, one (a command then goes unanswered).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any, ClassVar, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.wire.frames import euler_from_quat
from sitl.faults import FaultInjector
from sitl.mavlink_link import LinkStats, MavlinkLink, Stream
from sitl.mavlink_messages import TelemetryBuilder
from sitl.params import ParamStore
from sitl.vehicle import VehicleState

__all__ = ["MavlinkEndpoint", "VehicleLike"]

_log = logging.getLogger(__name__)

EventSink = Callable[[dict[str, Any]], None]

_CMD_SET_MESSAGE_INTERVAL = 511
_CMD_GET_MESSAGE_INTERVAL = 510
_CMD_REQUEST_MESSAGE = 512
_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
_RESULT_ACCEPTED = 0
_RESULT_DENIED = 2
_RESULT_UNSUPPORTED = 3
_RESULT_FAILED = 4


class VehicleLike(Protocol):
    """The part of :class:`sitl.vehicle.SimVehicle` the endpoint uses."""

    @property
    def params(self) -> ParamStore: ...

    def handle_command_long(self, command: int, params: Sequence[float]) -> int: ...

    def pop_command_acks(self) -> list[tuple[int, int]]: ...

    def set_attitude_target(self, *, q_wxyz: Sequence[float], thrust_norm: float,
                            type_mask: int = 0) -> None: ...

    def set_position_target_local_ned(self, *, x_m: float = ..., y_m: float = ...,
                                      z_m: float = ..., vx_m_s: float = ...,
                                      vy_m_s: float = ..., vz_m_s: float = ...,
                                      afx: float = ..., afy: float = ..., afz: float = ...,
                                      yaw_rad: float = ..., type_mask: int = 0) -> None: ...

    def receive_vision_pose(self, *, x_ned_m: float, y_ned_m: float, z_ned_m: float,
                            roll_rad: float = ..., pitch_rad: float = ...,
                            yaw_rad: float = ..., usec: int = ...) -> None: ...

    def state(self) -> VehicleState: ...

    def heartbeat_fields(self) -> tuple[int, int, int, int, int]: ...


# (message id, API-link rate Hz, GCS-link rate Hz)
_DEFAULT_STREAMS: tuple[tuple[int, float, float], ...] = (
    (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0, 1.0),
    (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0, 1.0),
    (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0, 1.0),
    (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0, 10.0),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50.0, 10.0),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, 20.0, 10.0),
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0, 5.0),
    (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5, 0.5),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, 50.0, 10.0),
)


class MavlinkEndpoint:
    """Translate between UDP MAVLink links and the in-process vehicle (single-threaded).

    Call :meth:`poll` from the real-time loop every tick; it reads what arrived, forwards it to
    the vehicle, sends due streams, deferred acks and delayed packets. Nothing blocks.
    """

    def __init__(
        self,
        *,
        vehicle: VehicleLike,
        autopilot: str,
        sysid: int = 1,
        api_port: int = 14540,
        gcs_port: int = 14550,
        host: str = "127.0.0.1",
        faults: FaultInjector | None = None,
        emit: EventSink | None = None,
    ) -> None:
        if autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be 'px4' or 'ardupilot', not {autopilot!r}")
        self._vehicle = vehicle
        self._autopilot = autopilot
        self._sysid = sysid
        self._faults = faults if faults is not None else FaultInjector()
        self._emit = emit if emit is not None else (lambda _event: None)
        self._telemetry = TelemetryBuilder(autopilot=autopilot)
        self._byte_wise = autopilot == "px4"
        self._pending_acks: dict[int, tuple[MavlinkLink, int, int]] = {}
        self._after_ack: list[int] = []
        self.counts: dict[str, int] = {}
        self._links = [
            self._open_link("api", host, api_port, 0),
            self._open_link("gcs", host, gcs_port, 1),
        ]

    # -- set-up ---------------------------------------------------------------------------

    def _open_link(self, name: str, host: str, port: int, rate_column: int) -> MavlinkLink:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((host, 0))
        sock.setblocking(False)
        streams = {}
        for msg_id, api_hz, gcs_hz in _DEFAULT_STREAMS:
            interval_s = 1.0 / (api_hz if rate_column == 0 else gcs_hz)
            streams[msg_id] = Stream(interval_s=interval_s, default_interval_s=interval_s)
        link = MavlinkLink(
            name=name,
            sock=sock,
            remote=(host, port),
            mav=None,
            faults=self._faults,
            streams=streams,
        )
        mav = mavlink.MAVLink(link, srcSystem=self._sysid, srcComponent=1)
        mav.robust_parsing = True
        link.mav = mav
        _log.info("MAVLink %s link: %s:%d -> %s:%d", name, *sock.getsockname(), host, port)
        return link

    @property
    def local_ports(self) -> dict[str, int]:
        """Local UDP port of each link (what the clients see as the vehicle's address)."""
        return {link.name: int(link.sock.getsockname()[1]) for link in self._links}

    def link_stats(self) -> dict[str, LinkStats]:
        """Counters per link name."""
        return {link.name: link.stats for link in self._links}

    def fileno_list(self) -> list[int]:
        """Socket descriptors, for ``select`` in the real-time loop."""
        return [link.sock.fileno() for link in self._links]

    def wait_readable(self, timeout_s: float) -> None:
        """Block up to ``timeout_s`` until a socket is readable (or return at once)."""
        if timeout_s <= 0.0:
            return
        select.select(self.fileno_list(), [], [], timeout_s)

    def close(self) -> None:
        """Close both sockets."""
        for link in self._links:
            link.sock.close()

    # -- the per-tick work ----------------------------------------------------------------

    def poll(self, now_s: float) -> None:
        """Read and handle input, then send deferred acks, due streams and delayed packets."""
        for link in self._links:
            for data in link.read_datagrams(now_s):
                self._parse(link, data)
        self._send_deferred_acks()
        state = None
        for link in self._links:
            for msg_id, stream in link.streams.items():
                if stream.interval_s <= 0.0 or now_s < stream.next_s:
                    continue
                stream.next_s = max(stream.next_s + stream.interval_s, now_s)
                if state is None:
                    state = self._vehicle.state()
                self._send_message(link, msg_id, state)
            link.flush_delayed(now_s)

    def _parse(self, link: MavlinkLink, data: bytes) -> None:
        # Each UDP datagram holds whole frames: start every datagram with a fresh parser state,
        # so a truncated or garbage datagram cannot swallow the next good one.
        link.mav.buf = bytearray()
        link.mav.buf_index = 0
        link.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        try:
            messages = link.mav.parse_buffer(data) or []
        except Exception:  # robust_parsing should make this unreachable; never die on input
            _log.warning("unparseable datagram on %s link (%d bytes)", link.name, len(data))
            link.stats.bad_in += 1
            return
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                link.stats.bad_in += 1
                continue
            try:
                self._dispatch(link, msg)
            except Exception:
                _log.exception("error handling %s on %s link", msg.get_type(), link.name)

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def _for_us(self, msg: Any) -> bool:
        """Broadcast or addressed to this system (and, when given, to component 1)."""
        if getattr(msg, "target_system", 0) not in (0, self._sysid):
            return False
        return getattr(msg, "target_component", 0) in (0, 1)

    def _dispatch(self, link: MavlinkLink, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if not link.peer_seen:
                link.peer_seen = True
                self._emit({"kind": "peer", "link": link.name, "sysid": msg.get_srcSystem(),
                            "compid": msg.get_srcComponent()})
            return
        handler = self._handlers.get(kind)
        if handler is None or not self._for_us(msg):
            return
        handler(self, link, msg)

    # -- commands -------------------------------------------------------------------------

    def _on_command_long(self, link: MavlinkLink, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]
        self._command(link, msg, int(msg.command), [float(p) for p in params])

    def _on_command_int(self, link: MavlinkLink, msg: Any) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z]
        self._command(link, msg, int(msg.command), [float(p) for p in params])

    def _command(self, link: MavlinkLink, msg: Any, command: int, params: list[float]) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        result = self._local_command(link, command, params)
        local = result is not None
        if result is None:
            try:
                result = int(self._vehicle.handle_command_long(command, params))
            except Exception:
                _log.exception("vehicle failed on command %d %s", command, params)
                result = _RESULT_FAILED
            self._pending_acks[command] = (link, *src)
        self._emit({"kind": "command", "link": link.name, "command": command,
                    "name": _command_name(command), "params": _json_floats(params),
                    "result": result, "result_name": _result_name(result),
                    "endpoint_handled": local})
        self._ack(link, command, result, src)
        for msg_id in self._after_ack:  # requested messages follow the ACK, as PX4 does
            self._send_message(link, msg_id, self._vehicle.state())
        self._after_ack.clear()

    def _ack(self, link: MavlinkLink, command: int, result: int, src: tuple[int, int]) -> None:
        link.mav.command_ack_send(command, result, 0, 0, src[0], src[1])

    def _send_deferred_acks(self) -> None:
        acks = self._vehicle.pop_command_acks()
        for command, result in acks:
            link, sysid, compid = self._pending_acks.get(command, (self._links[0], 0, 0))
            self._ack(link, command, result, (sysid, compid))
            self._emit({"kind": "command_ack", "link": link.name, "command": command,
                        "name": _command_name(command), "result": result,
                        "result_name": _result_name(result)})

    def _local_command(self, link: MavlinkLink, command: int, params: list[float]) -> int | None:
        """Commands the endpoint answers itself; ``None`` for the vehicle's."""
        if command == _CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(link, params[0], params[1])
        if command == _CMD_GET_MESSAGE_INTERVAL:
            msg_id = _as_int(params[0])
            stream = link.streams.get(msg_id) if msg_id is not None else None
            if stream is None:
                return _RESULT_UNSUPPORTED if msg_id is None else _RESULT_DENIED
            link.mav.message_interval_send(msg_id, int(stream.interval_s * 1e6))
            return _RESULT_ACCEPTED
        if command == _CMD_REQUEST_MESSAGE:
            msg_id = _as_int(params[0])
            if msg_id is None or not self._can_send(msg_id):
                return _RESULT_UNSUPPORTED
            self._after_ack.append(msg_id)
            return _RESULT_ACCEPTED
        if command == _CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return _RESULT_ACCEPTED
        return None

    def _set_message_interval(self, link: MavlinkLink, msg_id_f: float, interval_us: float) -> int:
        msg_id = _as_int(msg_id_f)
        if msg_id is None or not math.isfinite(interval_us):
            return _RESULT_DENIED
        if msg_id not in link.streams:
            if not self._can_send(msg_id):
                return _RESULT_UNSUPPORTED
            link.streams[msg_id] = Stream(interval_s=-1.0, default_interval_s=-1.0)
        stream = link.streams[msg_id]
        if interval_us < 0:
            stream.interval_s = -1.0  # -1: stop the stream
        elif interval_us == 0:
            stream.interval_s = stream.default_interval_s
        else:
            stream.interval_s = max(interval_us * 1e-6, 0.002)  # at most 500 Hz
        stream.next_s = 0.0
        return _RESULT_ACCEPTED

    def _can_send(self, msg_id: int) -> bool:
        return self._telemetry.can_build(msg_id)

    def _send_message(self, link: MavlinkLink, msg_id: int, state: VehicleState) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            msg = self._telemetry.heartbeat(link.mav, self._vehicle.heartbeat_fields())
        else:
            msg = self._telemetry.build(link.mav, msg_id, state)
        if msg is not None:
            link.mav.send(msg)

    # -- parameters -----------------------------------------------------------------------

    def _param_value(
        self, link: MavlinkLink, name: str, value: float, ptype: int, index: int
    ) -> None:
        encoded = value
        if ptype == mavlink.MAV_PARAM_TYPE_INT32 and self._byte_wise:
            encoded = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        count = len(self._vehicle.params)
        link.mav.param_value_send(name.encode(), encoded, ptype, count, index)

    def _on_param_request_list(self, link: MavlinkLink, msg: Any) -> None:
        params = self._vehicle.params
        for index, (name, value, ptype) in enumerate(params.list()):
            self._param_value(link, name, value, ptype, index)

    def _on_param_request_read(self, link: MavlinkLink, msg: Any) -> None:
        params = self._vehicle.params
        name = _param_name(msg.param_id)
        entry = params.by_index(msg.param_index) if msg.param_index >= 0 else None
        if entry is None and name in params:
            entry = params.entry(name)
        if entry is None:
            _log.info("PARAM_REQUEST_READ of unknown %r / index %d", name, msg.param_index)
            return
        self._param_value(link, entry.name, entry.value, entry.param_type,
                          params.index_of(entry.name))

    def _on_param_set(self, link: MavlinkLink, msg: Any) -> None:
        params = self._vehicle.params
        name = _param_name(msg.param_id)
        if name not in params:
            _log.info("PARAM_SET of unknown %r ignored", name)
            return
        entry = params.entry(name)
        value = float(msg.param_value)
        if entry.param_type == mavlink.MAV_PARAM_TYPE_INT32 and self._byte_wise:
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        stored = params.set(name, value)
        self._emit({"kind": "param_set", "link": link.name, "name": name,
                    "requested": _json_float(value), "value": stored})
        self._param_value(link, name, entry.value, entry.param_type, params.index_of(name))

    # -- setpoints and vision -------------------------------------------------------------

    def _on_set_attitude_target(self, link: MavlinkLink, msg: Any) -> None:
        self._count("set_attitude_target")
        self._vehicle.set_attitude_target(
            q_wxyz=tuple(float(v) for v in msg.q),
            thrust_norm=float(msg.thrust),
            type_mask=int(msg.type_mask),
        )

    def _on_set_position_target_local_ned(self, link: MavlinkLink, msg: Any) -> None:
        if int(msg.coordinate_frame) != mavlink.MAV_FRAME_LOCAL_NED:
            self._count("set_position_target_local_ned_bad_frame")
            return
        self._count("set_position_target_local_ned")
        self._vehicle.set_position_target_local_ned(
            x_m=float(msg.x), y_m=float(msg.y), z_m=float(msg.z),
            vx_m_s=float(msg.vx), vy_m_s=float(msg.vy), vz_m_s=float(msg.vz),
            afx=float(msg.afx), afy=float(msg.afy), afz=float(msg.afz),
            yaw_rad=float(msg.yaw), type_mask=int(msg.type_mask),
        )

    def _on_vision_position_estimate(self, link: MavlinkLink, msg: Any) -> None:
        self._count("vision_position_estimate")
        self._vehicle.receive_vision_pose(
            x_ned_m=float(msg.x), y_ned_m=float(msg.y), z_ned_m=float(msg.z),
            roll_rad=float(msg.roll), pitch_rad=float(msg.pitch), yaw_rad=float(msg.yaw),
            usec=int(msg.usec),
        )

    def _on_odometry(self, link: MavlinkLink, msg: Any) -> None:
        self._count("odometry")
        roll_rad, pitch_rad, yaw_rad = euler_from_quat(*(float(v) for v in msg.q))
        self._vehicle.receive_vision_pose(
            x_ned_m=float(msg.x), y_ned_m=float(msg.y), z_ned_m=float(msg.z),
            roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad, usec=int(msg.time_usec),
        )

    def _on_timesync(self, link: MavlinkLink, msg: Any) -> None:
        if msg.tc1 == 0:
            link.mav.timesync_send(time.monotonic_ns(), msg.ts1)

    _handlers: ClassVar[dict[str, Callable[[MavlinkEndpoint, MavlinkLink, Any], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "VISION_POSITION_ESTIMATE": _on_vision_position_estimate,
        "ODOMETRY": _on_odometry,
        "TIMESYNC": _on_timesync,
    }


# -- helpers ------------------------------------------------------------------------------


def _as_int(value: float) -> int | None:
    if not math.isfinite(value) or value != int(value) or value < 0:
        return None
    return int(value)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def _json_float(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _json_floats(values: Iterable[float]) -> list[float | None]:
    return [_json_float(v) for v in values]


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)
