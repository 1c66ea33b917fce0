"""The free-space guard of ``takeoff`` and ``drop``: a refusal ``disk_full`` before the disk is
full, not an ``internal`` error when the flight log or the payload state can no longer be
written (:func:`companion.flightlog.files.free_space_refusal`)."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from companion.config import CompanionConfig
from companion.flightlog.files import free_space_refusal
from companion.wire.mission import ReplyCode, refuse

__all__ = ["disk_refusal"]


def disk_refusal(
    config: CompanionConfig, *, statvfs: Callable[[str], os.statvfs_result] | None = None
) -> dict[str, Any] | None:
    """The ``disk_full`` refusal, or ``None`` when the log and state directories have
    ``log.min_free_mb`` free."""
    why = free_space_refusal(
        {"log": config.log_directory, "state": config.state_directory},
        min_free_bytes=int(config.log.min_free_mb * 1e6),
        statvfs=statvfs,
    )
    return None if why is None else refuse(ReplyCode.DISK_FULL, why)
