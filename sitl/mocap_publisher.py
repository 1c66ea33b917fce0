"""Mocap publisher of the real-time SITL: the vehicle's VICON-like poses on zenoh.

Poses (:mod:`companion.wire.pose` records) are published on ``vicon/<subject>/pose`` (default
subject ``drone1``) as ``SimVehicle.mocap_poses()`` releases them, i.e. at the plant config's
``mocap_rate_hz`` with its noise and capture-to-availability latency. During a
``mocap_dropout`` fault nothing is published (the vehicle's poses are drawn and discarded, so
sequence numbers jump across the gap, as a real VICON's frame counter would). During a
``malformed_poses`` fault garbage records (wrong length, bad magic, NaN, non-unit quaternion)
are published on the same key at the requested rate, beside the real poses. During a
``second_publisher`` fault each pose is followed by a second publisher's copy, and after a
``forged_pose`` request the next poses by forged copies (see :mod:`sitl.faults`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable

import zenoh

from companion.wire.pose import Pose, encode_pose
from sitl.faults import FaultInjector

__all__ = ["MocapPublisher", "pose_key"]

_log = logging.getLogger(__name__)

_MAX_GARBAGE_PER_CALL = 200


def pose_key(subject: str) -> str:
    """The zenoh key of ``subject``'s poses."""
    return f"vicon/{subject}/pose"


class MocapPublisher:
    """Publish poses and fault garbage on ``vicon/<subject>/pose``; call from one thread."""

    def __init__(self, *, session: zenoh.Session, subject: str, faults: FaultInjector) -> None:
        self.key = pose_key(subject)
        self._publisher = session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._faults = faults
        self._garbage_credit = 0.0
        self._last_s: float | None = None
        self.published = 0
        self.withheld = 0
        self.garbage = 0
        self.injected = 0

    def publish(self, poses: Iterable[Pose], *, now_s: float) -> None:
        """Publish ``poses`` (unless in a dropout) and any garbage due by ``now_s``."""
        dropout = self._faults.mocap_dropout(now_s=now_s)
        for pose in poses:
            if dropout:
                self.withheld += 1
                continue
            self._publisher.put(encode_pose(pose))
            self.published += 1
            for extra in self._faults.extra_poses(pose, now_s=now_s):
                self._publisher.put(encode_pose(extra))
                self.injected += 1
        self._publish_garbage(now_s)

    def _publish_garbage(self, now_s: float) -> None:
        last_s, self._last_s = self._last_s, now_s
        rate_hz = self._faults.malformed_rate_hz(now_s=now_s)
        if rate_hz <= 0.0 or last_s is None:
            self._garbage_credit = 0.0
            return
        self._garbage_credit += rate_hz * max(now_s - last_s, 0.0)
        count = min(math.floor(self._garbage_credit), _MAX_GARBAGE_PER_CALL)
        self._garbage_credit -= count
        self._garbage_credit = min(self._garbage_credit, float(_MAX_GARBAGE_PER_CALL))
        for _ in range(count):
            self._publisher.put(self._faults.garbage_record())
        self.garbage += count

    def close(self) -> None:
        """Undeclare the publisher."""
        self._publisher.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub
