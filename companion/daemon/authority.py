"""Who set the autopilot's flight mode: the daemon, or someone it must yield to.

The autopilot and the pilot always win. Every mode command the daemon sends (take-off,
offboard, hold, land) is announced here first (:meth:`ModeAuthority.command`); every flight
mode the autopilot reports is shown to :meth:`ModeAuthority.observe`. A reported mode that is
neither the one the daemon asked for, nor the mode it is leaving while the switch is under
way, nor the autopilot's own continuation of it (take-off ends in hold; on ArduPilot it runs
in GUIDED, MAVSDK's ``OFFBOARD``; a landing ends in hold once disarmed) is an **override**: a
failsafe (battery or geofence LAND/RTL, offboard loss), an RC switch, a ground station.

After an override the daemon owns no mode (:attr:`ModeAuthority.owned` is false) until it
sends a mode command of its own on an explicit request, and ``overridden_by`` names the mode
it yielded to. The daemon reads it to stop commanding at once and to refuse anything that
would take control back without such a request (a ``takeoff`` in the air, see
:mod:`companion.daemon.commands`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["CONTINUATIONS", "ModeAuthority"]

log = logging.getLogger(__name__)

#: Modes the autopilot moves to on its own at the end of a mode the daemon commanded.
CONTINUATIONS: dict[str, frozenset[str]] = {
    "TAKEOFF": frozenset({"HOLD", "OFFBOARD"}),
    "LAND": frozenset({"HOLD"}),
}
#: Reported while the mode is not yet known (never an override).
_UNKNOWN = "UNKNOWN"


class ModeAuthority:
    """Tracks whether the autopilot's mode is the daemon's (names as MAVSDK's FlightMode).

    ``on_override(mode, was)`` runs (on the event loop) when a mode the daemon did not command
    appears while it owned the mode."""

    def __init__(self, on_override: Callable[[str, str | None], None] | None = None) -> None:
        self.on_override = on_override
        #: The mode the autopilot reports now.
        self.mode = _UNKNOWN
        #: The mode the daemon last commanded, while it still owns the mode; else None.
        self.commanded: str | None = None
        #: The mode the daemon yielded to at the last override (None after a new command).
        self.overridden_by: str | None = None
        #: Monotonic time of the last override.
        self.overridden_t_s = -1.0
        self._accepted: frozenset[str] = frozenset()

    @property
    def owned(self) -> bool:
        """The daemon commanded the mode the autopilot is in now (or is switching to it)."""
        return self.commanded is not None and self.mode in self._accepted

    def command(self, mode: str) -> None:
        """The daemon is about to command ``mode`` on an explicit request or its own
        handback: until the autopilot reports it, the current mode is accepted too."""
        self.commanded = mode
        self.overridden_by = None
        self._accepted = frozenset({mode, self.mode}) | CONTINUATIONS.get(mode, frozenset())

    def claim(self) -> None:
        """An explicit request takes the current mode as the daemon's (``takeoff`` with
        ``take_control`` from the autopilot's hold): the last override is settled."""
        self.command(self.mode)

    def refused(self, previous: str | None) -> None:
        """The mode command was refused or failed: the daemon owns what it owned before it
        (``previous``: :attr:`commanded` before :meth:`command`)."""
        if previous is None:
            self.commanded, self._accepted = None, frozenset()
        else:
            self.command(previous)

    def observe(self, mode: str) -> None:
        """A flight mode reported by the autopilot (called on every change)."""
        if mode == self.mode:
            return
        self.mode = mode
        target = self.commanded
        if mode == _UNKNOWN or target is None:
            return
        if mode in self._accepted:
            if mode == target:  # the switch is done: the previous mode no longer counts
                self._accepted = frozenset({mode}) | CONTINUATIONS.get(mode, frozenset())
            elif mode in CONTINUATIONS.get(target, frozenset()):
                self.commanded = mode
                self._accepted = frozenset({mode}) | CONTINUATIONS.get(mode, frozenset())
            return
        self.commanded, self._accepted = None, frozenset()
        self.overridden_by = mode
        self.overridden_t_s = time.monotonic()
        log.warning("flight mode %s not commanded by the daemon (it commanded %s)", mode, target)
        if self.on_override is not None:
            self.on_override(mode, target)
