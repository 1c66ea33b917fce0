"""The logged signals of one drop, as the labels and the plots read them from a flight log."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["DropTrace", "trace_from_log", "trace_from_messages"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DropTrace:
    """The logged signals of one drop (one entry per ``/dob`` sample).

    t_s: sample times, s (monotonic clock of the logging host). z_m: measured altitude, m (up).
    u_a2: the DOB channel's applied input (``/dob.u_a2``), DOB-channel units.
    t_drop_s: time of the ``drop_command`` event, s. mode: ``thrust`` or ``position``.
    d_hat_a: the DOB's estimate (logged, kept for plots; not used by the label).
    """

    t_s: FloatArray
    z_m: FloatArray
    u_a2: FloatArray
    t_drop_s: float
    mode: str
    d_hat_a: FloatArray | None = None
    mass_kg: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)



def trace_from_messages(
    dob: list[dict[str, Any]], events: list[dict[str, Any]], *, meta: dict[str, Any] | None = None
) -> DropTrace:
    """Build a :class:`DropTrace` from ``/dob`` and ``/event`` message dicts (first drop)."""
    drops = [e for e in events if e.get("kind") == "drop_command"]
    if not drops:
        raise ValueError("no drop_command event in /event")
    if not dob:
        raise ValueError("no /dob samples")
    mass = drops[0].get("mass_kg")

    def col(name: str) -> FloatArray:
        return np.array(
            [np.nan if m.get(name) is None else float(m[name]) for m in dob], dtype=np.float64
        )

    return DropTrace(
        t_s=col("t_s"),
        z_m=col("z_m"),
        u_a2=col("u_a2"),
        d_hat_a=col("d_hat_a"),
        t_drop_s=float(drops[0]["t_s"]),
        mode=str(dob[0].get("mode", "thrust")),
        mass_kg=None if mass is None else float(mass),
        meta=dict(meta or {}),
    )


def trace_from_log(path: Path) -> DropTrace:
    """Read a flight log of the daemon or of an in-process flight (``/dob``, ``/event``,
    ``/config``) into a trace."""
    from companion.flightlog import read_flight_log

    log = read_flight_log(Path(path))
    dob = [msg for _, msg in log.get("/dob", [])]
    events = [msg for _, msg in log.get("/event", [])]
    try:
        return trace_from_messages(dob, events, meta={"config": log.config, "path": str(path)})
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
