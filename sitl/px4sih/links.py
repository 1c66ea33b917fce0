"""The rig's two MAVLink links to PX4: its own ground link and the API-link proxy.

PX4 (``-i N``) listens on UDP 18570+N (GCS link) and 14580+N (API link) and answers whoever
on 127.0.0.1 sent to it first (its ``mavlink_receiver`` fixes the partner address at the first
localhost packet). So neither link binds a fixed port: each binds a free one and PX4 follows.

:class:`GroundLink` is the rig's ground station on the GCS link: it raises the rate of
HIL_STATE_QUATERNION (SIH ground truth) with MAV_CMD_SET_MESSAGE_INTERVAL, reads and sets
parameters (PARAM_REQUEST_READ / PARAM_SET, checked against the PARAM_VALUE echo), follows
SYS_STATUS (the pre-arm bit), LOCAL_POSITION_NED and the heartbeat, and can send commands and
VISION_POSITION_ESTIMATE. It can also forward the GCS link to a client port (a test's
pymavlink ``udpin``), both ways.

:class:`ApiProxy` sits between a client (the daemon's MAVSDK, ``udpin://`` on the client
port) and PX4's API link and forwards every datagram unchanged, except for the packet faults
of :class:`sitl.faults.FaultInjector` (loss, latency, cut, both directions). It parses what
the client sends and reports every COMMAND_LONG / COMMAND_INT to a callback: that is how the
rig sees the payload release command.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl.faults import FaultInjector

__all__ = ["ApiProxy", "GroundLink", "LinkCounters"]

_log = logging.getLogger(__name__)
_UDP_MAX_B = 65535
_PX4_COMPID = 1
_GCS_SYSID = 255
_GCS_COMPID = 190
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
_INT_PARAM_TYPES = frozenset({1, 2, 3, 4, 5, 6})  # MAV_PARAM_TYPE_UINT8 .. INT32
MSG_ID_HIL_STATE_QUATERNION = 115
MAV_CMD_SET_MESSAGE_INTERVAL = 511


def _codec(sysid: int, compid: int) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


#: Messages the ground link decodes; the rest of PX4's GCS streams are only forwarded.
_GROUND_WANTED = frozenset({0, 1, 22, 32, 49, 77, 115, 253})  # HEARTBEAT SYS_STATUS
# PARAM_VALUE LOCAL_POSITION_NED GPS_GLOBAL_ORIGIN COMMAND_ACK HIL_STATE_QUATERNION STATUSTEXT


def split_frames(data: bytes) -> list[tuple[int, bytes]]:
    """The MAVLink frames of a datagram as ``(msgid, frame bytes)``; bytes that start no frame
    are skipped. PX4 packs several messages into one datagram; picking the frames by id before
    decoding spares the CPU the ~800 messages/s of the GCS streams the rig does not read.

    >>> hb = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(9) + b"ck"
    >>> [(i, len(f)) for i, f in split_frames(b"x" + hb + hb)]
    [(0, 21), (0, 21)]
    """
    out: list[tuple[int, bytes]] = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif magic == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
            msgid = data[i + 5]
        else:
            i += 1
            continue
        if i + size > n:
            break
        out.append((msgid, data[i : i + size]))
        i += size
    return out


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def _drain(sock: socket.socket) -> list[bytes]:
    out: list[bytes] = []
    while True:
        try:
            data, _addr = sock.recvfrom(_UDP_MAX_B)
        except (BlockingIOError, InterruptedError):
            return out
        except OSError:  # ICMP port unreachable from an earlier send
            continue
        out.append(data)


def _sendto(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> bool:
    try:
        sock.sendto(data, addr)
    except OSError:  # nobody listening yet or buffer full: UDP drops it
        return False
    return True


@dataclass
class LinkCounters:
    """Datagram counters of one link (for the events file and tests)."""

    to_px4: int = 0
    from_px4: int = 0
    dropped: int = 0
    delayed: int = 0


class GroundLink:
    """The rig's ground station on PX4's GCS link (module docstring). Thread-safe sends."""

    def __init__(
        self,
        *,
        px4_port: int,
        px4_sysid: int = 1,
        client_port: int | None = None,
        on_message: Callable[[Any, float], None] | None = None,
    ) -> None:
        self._px4 = ("127.0.0.1", px4_port)
        self.sysid = px4_sysid
        self._sock = _udp_socket()
        self._client = None if client_port is None else ("127.0.0.1", client_port)
        self._client_sock = _udp_socket() if client_port is not None else None
        self._tx = _codec(_GCS_SYSID, _GCS_COMPID)
        self._rx = _codec(_GCS_SYSID, _GCS_COMPID)
        self._tx_lock = threading.Lock()
        self._cond = threading.Condition()
        self._params: dict[str, float] = {}
        self._acks: dict[int, int] = {}
        self._on_message = on_message
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-ground-link", daemon=True)
        self.counters = LinkCounters()
        self.prearm_ok = False
        self.armed = False
        self.custom_mode = 0
        self.heartbeat_mono_s = math.nan
        self.local_position_mono_s = math.nan
        self.local_position_z_ned_m = math.nan
        self.truth_count = 0
        self.origin_reported = False
        self.statustext: deque[str] = deque(maxlen=50)

    @property
    def local_port(self) -> int:
        return int(self._sock.getsockname()[1])

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._sock.close()
        if self._client_sock is not None:
            self._client_sock.close()

    # ---------------------------------------------------------------- receive thread
    def _run(self) -> None:
        socks = [self._sock] + ([self._client_sock] if self._client_sock is not None else [])
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:  # the GCS heartbeat also claims the link (first sender wins)
                self.send("heartbeat_send", 6, 8, 0, 0, 4)  # MAV_TYPE_GCS, AUTOPILOT_INVALID
                next_hb = now + 1.0
            try:
                ready, _, _ = select.select(socks, [], [], 0.05)
            except (OSError, ValueError):
                return
            for sock in ready:
                if sock is self._sock:
                    self._from_px4(_drain(sock))
                else:
                    for data in _drain(sock):
                        if _sendto(self._sock, data, self._px4):
                            self.counters.to_px4 += 1

    def _from_px4(self, datagrams: Sequence[bytes]) -> None:
        for data in datagrams:
            self.counters.from_px4 += 1
            if self._client_sock is not None and self._client is not None:
                _sendto(self._client_sock, data, self._client)
            t_mono = time.monotonic()
            for msgid, frame in split_frames(data):
                if msgid not in _GROUND_WANTED:
                    continue
                try:
                    msgs = self._rx.parse_buffer(frame) or []
                except Exception:  # robust_parsing: a corrupt frame is skipped
                    continue
                for msg in msgs:
                    self._handle(msg, t_mono)

    def _handle(self, msg: Any, t_mono: float) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() != self.sysid:
            return
        if kind == "HIL_STATE_QUATERNION":
            self.truth_count += 1
        elif kind == "PARAM_VALUE":
            value = float(msg.param_value)
            if msg.param_type in _INT_PARAM_TYPES:  # PX4 sends an integer's bytes as a float
                value = float(struct.unpack("<i", struct.pack("<f", value))[0])
            with self._cond:
                self._params[str(msg.param_id).rstrip("\x00")] = value
                self._cond.notify_all()
        elif kind == "COMMAND_ACK":
            with self._cond:
                self._acks[int(msg.command)] = int(msg.result)
                self._cond.notify_all()
        elif kind == "SYS_STATUS":
            self.prearm_ok = bool(msg.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == _PX4_COMPID:
            self.armed = bool(msg.base_mode & 128)
            self.custom_mode = int(msg.custom_mode)
            self.heartbeat_mono_s = t_mono
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin_reported = True
        elif kind == "LOCAL_POSITION_NED":
            self.local_position_mono_s = t_mono
            self.local_position_z_ned_m = float(msg.z)
        elif kind == "STATUSTEXT":
            text = str(msg.text).rstrip("\x00")
            self.statustext.append(text)
            _log.info("PX4: %s", text)
        if self._on_message is not None:
            self._on_message(msg, t_mono)

    # ---------------------------------------------------------------- sending
    def send(self, method: str, *args: Any) -> None:
        """Encode with pymavlink's ``<message>_send`` ``method`` and send to PX4."""
        with self._tx_lock:
            msg = getattr(self._tx, method.removesuffix("_send") + "_encode")(*args)
            data = msg.pack(self._tx)
            self._tx.seq = (self._tx.seq + 1) % 256
        if _sendto(self._sock, data, self._px4):
            self.counters.to_px4 += 1

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send("command_long_send", self.sysid, _PX4_COMPID, command, confirmation, *p[:7])

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG, resent every 0.5 s until a COMMAND_ACK; its result (None: no ack)."""
        with self._cond:
            self._acks.pop(command, None)
        deadline = time.monotonic() + timeout_s
        n = 0
        while time.monotonic() < deadline:
            self.command_long(command, *params, confirmation=n)
            n += 1
            with self._cond:
                if self._cond.wait_for(lambda: command in self._acks, 0.5):
                    result = self._acks[command]
                    if result != 5:  # IN_PROGRESS: wait for the final ack
                        return result
        return None

    def set_message_interval(self, msg_id: int, rate_hz: float) -> int | None:
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def param_get(self, name: str, *, timeout_s: float = 5.0) -> float:
        """A parameter's value (PARAM_REQUEST_READ, resent every 0.5 s)."""
        with self._cond:
            self._params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send("param_request_read_send", self.sysid, _PX4_COMPID, name.encode(), -1)
            with self._cond:
                if self._cond.wait_for(lambda: name in self._params, 0.5):
                    return self._params[name]
        raise TimeoutError(f"PX4 did not report parameter {name}")

    def param_set(self, name: str, value: float, *, timeout_s: float = 3.0) -> float:
        """Set a REAL32 parameter; returns PX4's echo once it equals ``value`` (float32)."""
        want = float(struct.unpack("<f", struct.pack("<f", value))[0])
        with self._cond:
            self._params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send("param_set_send", self.sysid, _PX4_COMPID, name.encode(), value, 9)
            with self._cond:
                if self._cond.wait_for(lambda: self._params.get(name) == want, 0.3):
                    return self._params[name]
        raise TimeoutError(f"PX4 did not confirm {name} = {value}")


@dataclass
class _Delayed:
    queue: deque[tuple[float, bytes]] = field(default_factory=deque)


class ApiProxy:
    """Forward the API link between a client port and PX4 (module docstring)."""

    def __init__(
        self,
        *,
        px4_port: int,
        client_port: int,
        faults: FaultInjector,
        on_command: Callable[[Any, float], None],
    ) -> None:
        self._px4 = ("127.0.0.1", px4_port)
        self._client = ("127.0.0.1", client_port)
        self._px4_sock = _udp_socket()
        self._client_sock = _udp_socket()
        self._faults = faults
        self._on_command = on_command
        self._parser = _codec(0, 0)
        self._to_px4 = _Delayed()
        self._to_client = _Delayed()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-api-proxy", daemon=True)
        self.counters = LinkCounters()
        self.claimed = False

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._px4_sock.close()
        self._client_sock.close()

    def _run(self) -> None:
        socks = [self._px4_sock, self._client_sock]
        next_claim_s = 0.0
        while not self._stop.is_set():
            if not self.claimed and time.monotonic() >= next_claim_s:
                # PX4 answers the first localhost sender; the client (a MAVSDK udpin) says
                # nothing before it hears PX4, so the proxy claims the link with one byte
                # that PX4's parser discards (no message, no heartbeat of a phantom system).
                _sendto(self._px4_sock, b"\x00", self._px4)
                next_claim_s = time.monotonic() + 0.2
            pending = [q.queue[0][0] for q in (self._to_px4, self._to_client) if q.queue]
            wait_s = 0.05 if not pending else max(0.0, min(0.05, min(pending) - time.monotonic()))
            try:
                ready, _, _ = select.select(socks, [], [], wait_s)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            for sock in ready:
                if sock is self._client_sock:
                    for data in _drain(sock):
                        self._inspect(data, now)
                        self._pass(data, now, self._to_px4, self._px4_sock, self._px4, True)
                else:
                    for data in _drain(sock):
                        self.claimed = True  # PX4 answers: the link is ours
                        self._pass(data, now, self._to_client, self._client_sock, self._client,
                                   False)  # fmt: skip
            self._flush(now)

    def _pass(
        self,
        data: bytes,
        now: float,
        delayed: _Delayed,
        sock: socket.socket,
        addr: tuple[str, int],
        to_px4: bool,
    ) -> None:
        if self._faults.drop_packet(now_s=now):
            self.counters.dropped += 1
            return
        latency_s = self._faults.latency_s(now_s=now)
        if latency_s > 0.0 or delayed.queue:  # a queue that still holds packets keeps order
            delayed.queue.append((now + latency_s, data))
            self.counters.delayed += 1
            return
        if _sendto(sock, data, addr):
            if to_px4:
                self.counters.to_px4 += 1
            else:
                self.counters.from_px4 += 1

    def _flush(self, now: float) -> None:
        for delayed, sock, addr in (
            (self._to_px4, self._px4_sock, self._px4),
            (self._to_client, self._client_sock, self._client),
        ):
            while delayed.queue and delayed.queue[0][0] <= now:
                _sendto(sock, delayed.queue.popleft()[1], addr)

    def _inspect(self, data: bytes, now: float) -> None:
        for msgid, frame in split_frames(data):
            if msgid not in (75, 76):  # COMMAND_INT, COMMAND_LONG
                continue
            try:
                msgs = self._parser.parse_buffer(frame) or []
            except Exception:  # robust_parsing: a corrupt frame is forwarded, not parsed
                continue
            for msg in msgs:
                try:
                    self._on_command(msg, now)
                except Exception:
                    _log.exception("command callback failed")
