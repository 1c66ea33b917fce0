"""One UDP MAVLink link of the SITL: socket, pymavlink codec, stream table, fault queues.

Packet faults from :class:`sitl.faults.FaultInjector` apply per packet in both directions:
loss (or a cut link) drops it, latency holds it in a FIFO until due. A FIFO that still holds
packets keeps order after the latency fault ends (later packets queue behind it).
"""

from __future__ import annotations

import socket
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from sitl.faults import FaultInjector

__all__ = ["LinkStats", "MavlinkLink", "Stream"]

_UDP_MAX_B = 65535


@dataclass
class LinkStats:
    """Packet counters of one link (for the events file and tests)."""

    sent: int = 0
    received: int = 0
    dropped_out: int = 0
    dropped_in: int = 0
    bad_in: int = 0


@dataclass
class Stream:
    """A periodic message on one link: interval (≤ 0: off), its default, next due time, s."""

    interval_s: float
    default_interval_s: float
    next_s: float = 0.0


@dataclass
class MavlinkLink:
    """One UDP link: local socket, encoder/parser, streams and fault delay queues."""

    name: str
    sock: socket.socket
    remote: tuple[str, int]
    mav: Any
    faults: FaultInjector
    streams: dict[int, Stream]
    stats: LinkStats = field(default_factory=LinkStats)
    out_queue: deque[tuple[float, bytes]] = field(default_factory=deque)
    in_queue: deque[tuple[float, bytes]] = field(default_factory=deque)
    peer_seen: bool = False

    # pymavlink's MAVLink object calls file.write(buf) for every packed message.
    def write(self, buf: bytes) -> None:
        now_s = time.monotonic()
        if self.faults.drop_packet(now_s=now_s):
            self.stats.dropped_out += 1
            return
        latency_s = self.faults.latency_s(now_s=now_s)
        if latency_s > 0.0 or self.out_queue:
            self.out_queue.append((now_s + latency_s, bytes(buf)))
            return
        self._sendto(buf)

    def _sendto(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.remote)
            self.stats.sent += 1
        except OSError:  # nobody listening yet (ECONNREFUSED) or buffer full: UDP drops it
            pass

    def flush_delayed(self, now_s: float) -> None:
        while self.out_queue and self.out_queue[0][0] <= now_s:
            self._sendto(self.out_queue.popleft()[1])

    def read_datagrams(self, now_s: float) -> list[bytes]:
        """Non-blocking: every datagram that is due (after loss and latency faults)."""
        due: list[bytes] = []
        while True:
            try:
                data, _addr = self.sock.recvfrom(_UDP_MAX_B)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from an earlier send
                continue
            self.stats.received += 1
            if self.faults.drop_packet(now_s=now_s):
                self.stats.dropped_in += 1
                continue
            latency_s = self.faults.latency_s(now_s=now_s)
            if latency_s > 0.0 or self.in_queue:
                self.in_queue.append((now_s + latency_s, data))
            else:
                due.append(data)
        while self.in_queue and self.in_queue[0][0] <= now_s:
            due.append(self.in_queue.popleft()[1])
        return due
