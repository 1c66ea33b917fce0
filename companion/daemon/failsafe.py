"""The daemon's failsafe and link state machine. The autopilot and the pilot always win.

* stale mocap (no pose for ``failsafe.stale_mocap_timeout_s``) → no setpoint is computed from
  stale data: commanding stops and, if the autopilot is still in the offboard mode the daemon
  commanded, it is told to hold (or land, per ``failsafe.stale_mocap_action``); the daemon is
  the one giving up here, so it hands back;
* any flight mode the daemon did not command (the autopilot's offboard-loss, battery or
  geofence failsafe, an RC switch, a ground station; see
  :class:`~companion.daemon.authority.ModeAuthority`) → ``offboard_lost``: commanding stops at
  once and **no** mode command is sent, then or later: the autopilot or the pilot has the
  vehicle;
* the control loop stalled (no iteration for ``failsafe.max_loop_gap_s``: a hung event loop)
  → ``loop_stalled``: nothing was sent meanwhile, so the autopilot's offboard-loss failsafe
  has taken over or will; commanding does not resume and no mode is commanded;
* MAVLink link lost → ``link_lost``: commanding stops. The autopilot's own offboard-loss
  failsafe acts on the silence. When the link is back nothing is commanded and control is not
  resumed: the mode may have changed meanwhile (the autopilot's failsafe did change it) and
  taking it back would override that.

A failsafe stays latched (``status`` shows it) until a new explicit request (``takeoff``,
``land``, ``abort``) clears it; only such a request lets the daemon command again. Every
transition is logged as a ``failsafe`` event with the action taken (``hold``, ``land`` or
``none``).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from companion.config import CompanionConfig
from companion.daemon.mocap_input import MocapInput
from companion.daemon.vehicle_link import VehicleLink
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder

__all__ = ["Failsafe"]

log = logging.getLogger(__name__)

#: How long the hold (or land) of a stale-mocap handback may take.
_ACTION_TIMEOUT_S = 3.0


class Failsafe:
    """:meth:`trigger` is called from the control loop; :meth:`run` carries out the handback
    of a stale-mocap failsafe and follows the link."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        link: VehicleLink,
        sequencer: FlightSequencer,
        mocap: MocapInput,
        recorder: FlightRecorder,
    ) -> None:
        self.config = config
        self.link = link
        self.sequencer = sequencer
        self.mocap = mocap
        self.recorder = recorder
        #: The active failsafe (``stale_mocap``, ``offboard_lost``, ``loop_stalled``,
        #: ``link_lost``) or None.
        self.reason: str | None = None
        #: Set while a failsafe is active (for waiters: a drop's window ends early).
        self.triggered = asyncio.Event()
        self._wakeup = asyncio.Event()

    def clear(self) -> None:
        self.reason = None
        self.triggered.clear()

    def trigger(self, reason: str) -> None:
        """Stop commanding now. For ``stale_mocap`` the daemon hands its offboard mode back
        (in :meth:`run`); for anything else the autopilot already has the vehicle and nothing
        is commanded."""
        self.reason = reason
        self.triggered.set()
        self.sequencer.disengage()
        age = self.mocap.age_s()
        fs = self.config.failsafe
        action = fs.stale_mocap_action if reason == "stale_mocap" else "none"
        self.recorder.event(
            time.monotonic(),
            "failsafe",
            reason=reason,
            flight_mode=self.link.state.flight_mode,
            action=action,
            mocap_age_s=None if math.isinf(age) else age,
        )
        if reason == "stale_mocap":
            log.error("failsafe: %s; handing control back to the autopilot (%s)", reason, action)
            self._wakeup.set()
        else:
            log.error(
                "failsafe: %s (flight mode %s); control ended, no mode commanded",
                reason,
                self.link.state.flight_mode,
            )

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._action_loop(), name="failsafe_loop")
            tg.create_task(self._link_loop(), name="link_loop")

    async def _action_loop(self) -> None:
        link = self.link
        while True:
            await self._wakeup.wait()
            self._wakeup.clear()
            # Only the offboard mode the daemon commanded is handed back: had the autopilot
            # or the pilot switched meanwhile, that mode stands.
            if not (link.authority.owned and link.state.flight_mode == "OFFBOARD"):
                log.warning(
                    "stale mocap: flight mode %s is not the daemon's offboard; nothing commanded",
                    link.state.flight_mode,
                )
                continue
            try:
                async with asyncio.timeout(_ACTION_TIMEOUT_S):
                    if self.config.failsafe.stale_mocap_action == "land":
                        await link.land()
                    else:
                        await link.hold()
            except Exception as exc:
                log.error("failsafe action failed: %s", exc)

    async def _link_loop(self) -> None:
        link = self.link
        while True:
            await link.link_changed.wait()
            link.link_changed.clear()
            t = time.monotonic()
            if not link.link_up:
                was = self.sequencer.controlling
                self.sequencer.disengage()
                self.reason = "link_lost"
                self.triggered.set()
                self.recorder.event(
                    t, "failsafe", reason="link_lost", was_controlling=was, action="none"
                )
                continue
            # Back: nothing is commanded and control is not resumed (see the module docstring).
            self.recorder.event(
                t,
                "link_restored",
                reconnects=link.reconnects,
                flight_mode=link.state.flight_mode,
                failsafe=self.reason,
            )
