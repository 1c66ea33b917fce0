"""The daemon's failsafe and link state machine.

* stale mocap (no pose for ``failsafe.stale_mocap_timeout_s``) → no setpoint is computed from
  stale data: commanding stops and the autopilot is told to hold (or land, per
  ``failsafe.stale_mocap_action``);
* the autopilot leaving offboard on its own (its offboard-loss failsafe, a pilot) →
  ``offboard_lost``: commanding stops, offboard stop → hold;
* MAVLink link lost → ``link_lost``: commanding stops; after the reconnect offboard is resumed
  only if ``failsafe.resume_offboard_after_reconnect``, else the autopilot is told to hold.

Every transition is logged as a ``failsafe`` event and shown in ``status``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from companion.config import CompanionConfig
from companion.daemon.mocap_input import MocapInput
from companion.daemon.offboard import OffboardEntry
from companion.daemon.vehicle_link import VehicleLink
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder

__all__ = ["Failsafe"]

log = logging.getLogger(__name__)


class Failsafe:
    """:meth:`trigger` is called from the control loop; :meth:`run` carries out the actions
    (hold, land) and follows the link."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        link: VehicleLink,
        sequencer: FlightSequencer,
        mocap: MocapInput,
        offboard: OffboardEntry,
        recorder: FlightRecorder,
    ) -> None:
        self.config = config
        self.link = link
        self.sequencer = sequencer
        self.mocap = mocap
        self.offboard = offboard
        self.recorder = recorder
        #: The active failsafe (``stale_mocap``, ``offboard_lost``, ``link_lost``) or None.
        self.reason: str | None = None
        self._wakeup = asyncio.Event()
        self._resume_after_reconnect = False

    def clear(self) -> None:
        self.reason = None

    def trigger(self, reason: str) -> None:
        """Stop commanding now and hand control back to the autopilot (in :meth:`run`)."""
        self.reason = reason
        self.sequencer.disengage()
        age = self.mocap.age_s()
        fs = self.config.failsafe
        action = fs.stale_mocap_action if reason == "stale_mocap" else "hold"
        self.recorder.event(
            time.monotonic(),
            "failsafe",
            reason=reason,
            flight_mode=self.link.state.flight_mode,
            action=action,
            mocap_age_s=None if math.isinf(age) else age,
        )
        log.error("failsafe: %s; handing control back to the autopilot", reason)
        self._wakeup.set()

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._action_loop(), name="failsafe_loop")
            tg.create_task(self._link_loop(), name="link_loop")

    async def _action_loop(self) -> None:
        while True:
            await self._wakeup.wait()
            self._wakeup.clear()
            try:
                if (
                    self.reason == "stale_mocap"
                    and self.config.failsafe.stale_mocap_action == "land"
                ):
                    await self.link.land()
                else:
                    await self.link.stop_offboard_hold()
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
                self.recorder.event(t, "failsafe", reason="link_lost", was_controlling=was)
                self._resume_after_reconnect = was
                continue
            self.recorder.event(t, "link_restored", reconnects=link.reconnects)
            resume = self._resume_after_reconnect
            if self.reason == "link_lost":
                self.reason = None
            if not resume:
                continue
            if not self.config.failsafe.resume_offboard_after_reconnect:
                # Not resuming: make sure the autopilot holds and MAVSDK stops streaming.
                self._wakeup.set()
                continue
            try:
                await self.offboard.enter(self.sequencer.law.z_ref_m)
                self.recorder.event(time.monotonic(), "mode", action="offboard_resumed")
            except Exception as exc:
                log.error("resuming offboard after reconnect failed: %s", exc)
