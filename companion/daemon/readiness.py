"""Whether the daemon is flying the vehicle itself: no failsafe, armed, in control in
offboard. The refusal of a command that needs that (a drop, an identification excitation),
or ``None``."""

from __future__ import annotations

from typing import Any, Protocol

from companion.wire.mission import ReplyCode, refuse

__all__ = ["in_control_refusal"]


class _Failsafe(Protocol):
    reason: str | None


class _Sequencer(Protocol):
    @property
    def controlling(self) -> bool: ...


def in_control_refusal(
    *, failsafe: _Failsafe, link: Any, sequencer: _Sequencer
) -> dict[str, Any] | None:
    """``failsafe``, ``not_armed`` or ``not_offboard``, checked in that order; ``None`` if
    the daemon is in offboard control of an armed vehicle with no failsafe active."""
    if failsafe.reason is not None:
        return refuse(ReplyCode.FAILSAFE, f"failsafe active: {failsafe.reason}")
    st = link.state
    if not st.armed:
        return refuse(ReplyCode.NOT_ARMED, "the vehicle is not armed")
    if not sequencer.controlling or st.flight_mode != "OFFBOARD":
        return refuse(ReplyCode.NOT_OFFBOARD, f"not in offboard control (mode {st.flight_mode})")
    return None
