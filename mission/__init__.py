"""Mission client of the companion daemon: ``takeoff``, ``goto``, ``drop``, ``identify``,
``land``, ``abort``, ``status``.

>>> from mission import drop_sync  # doctest: +SKIP
>>> report = drop_sync(0.095, dob="hybrid")  # doctest: +SKIP
>>> report.accepted, report.l2_m  # doctest: +SKIP
(True, 0.41)

Wire format: :mod:`companion.wire.mission`. CLI: ``python -m mission --help``.
"""

from companion.wire.mission import DropReport, IdentifyReply, Reply, ReplyCode, StatusReply
from mission.client import (
    DEFAULT_CONNECT,
    DEFAULT_VEHICLE,
    MissionError,
    MissionTimeoutError,
    MissionUnreachableError,
    abort,
    abort_sync,
    drop,
    drop_sync,
    goto,
    goto_sync,
    identify,
    identify_sync,
    land,
    land_sync,
    read_token_file,
    request,
    status,
    status_sync,
    takeoff,
    takeoff_sync,
)

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_VEHICLE",
    "DropReport",
    "IdentifyReply",
    "MissionError",
    "MissionTimeoutError",
    "MissionUnreachableError",
    "Reply",
    "ReplyCode",
    "StatusReply",
    "abort",
    "abort_sync",
    "drop",
    "drop_sync",
    "goto",
    "goto_sync",
    "identify",
    "identify_sync",
    "land",
    "land_sync",
    "read_token_file",
    "request",
    "status",
    "status_sync",
    "takeoff",
    "takeoff_sync",
]
