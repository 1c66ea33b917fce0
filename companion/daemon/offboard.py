"""Offboard entry in the daemon (engage the sequencer, let it stream, switch, confirm) and
the handback.

The handback commands hold only if the autopilot is still in the offboard mode the daemon
commanded (:attr:`VehicleLink.authority`): a mode the autopilot or the pilot chose is never
replaced. An entry that is cancelled (a ``land``/``abort`` preempting the ``takeoff``,
shutdown) stops commanding and sends nothing: whoever cancelled it commands the mode."""

from __future__ import annotations

import asyncio
import logging
import time

from companion.config import CompanionConfig
from companion.daemon import preflight
from companion.daemon.flight_vehicle import MavsdkFlightVehicle
from companion.daemon.mocap_input import MocapInput
from companion.daemon.vehicle_link import VehicleLink
from companion.flight.sequencer import FlightSequencer, Phase
from companion.flightlog.recorder import FlightRecorder
from companion.tasks import wait_until

__all__ = ["OffboardEntry", "OffboardRefusedError"]

log = logging.getLogger(__name__)

#: How long the autopilot may take to report offboard after the request (MAVSDK's own
#: command timeout is about 2 s).
CONFIRM_TIMEOUT_S = 3.0
#: How long the handback on shutdown may take before the daemon exits anyway.
HANDBACK_TIMEOUT_S = 1.0


class OffboardRefusedError(RuntimeError):
    """Offboard entry refused before anything was commanded (the autopilot's set-up)."""


class OffboardEntry:
    """Takes control at the newest mocap pose with the configured DOB running from here (it
    starts at zero state; a hybrid drop keeps its state). The sequencer streams setpoints for
    ``stream_s`` of mocap frames, then this asks MAVSDK for offboard and waits until the
    autopilot reports it."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        sequencer: FlightSequencer,
        vehicle: MavsdkFlightVehicle,
        link: VehicleLink,
        mocap: MocapInput,
        recorder: FlightRecorder,
    ) -> None:
        self.config = config
        self.sequencer = sequencer
        self.vehicle = vehicle
        self.link = link
        self.mocap = mocap
        self.recorder = recorder

    async def enter(self, z_ref_m: float) -> None:
        """Engage and switch to offboard. On a refused, unconfirmed or interrupted switch
        (a failsafe disengaged the sequencer meanwhile) it raises, having stopped commanding;
        if the autopilot is in the offboard mode the daemon commanded by then, it is told to
        hold (any other mode, a pilot's or a failsafe's, is left alone; on a cancellation
        nothing is commanded)."""
        rp = self.mocap.latest
        if rp is None:
            raise RuntimeError("no mocap pose to engage at")
        findings = preflight.check_offboard_entry(
            mocap_z_m=rp.pose.z_m,
            autopilot_z_ned_m=self.link.autopilot_z_ned_m(),
            config=self.config,
        )
        if preflight.has_errors(findings):
            self.recorder.event(
                time.monotonic(),
                "preflight",
                stage="offboard",
                findings=[f.to_json() for f in findings],
            )
            raise OffboardRefusedError(preflight.format_findings(preflight.errors(findings)))
        seq = self.sequencer
        self.vehicle.offboard_requested.clear()
        info = seq.engage(z_ref_m=z_ref_m, pose=rp.pose, t_s=rp.t_rx_s, dob=self.config.control.dob)
        self.recorder.event(
            time.monotonic(), "mode", action="engage", engage_thrust=info.thrust_norm
        )
        try:
            async with asyncio.timeout(seq.stream_s + CONFIRM_TIMEOUT_S):
                await self.vehicle.offboard_requested.wait()
            self.vehicle.offboard_requested.clear()
            if not seq.controlling:  # disengaged while streaming
                raise OffboardRefusedError("control stopped before the switch to offboard")
            await self.link.start_offboard()

            def confirmed() -> bool:
                return seq.phase is Phase.OFFBOARD

            async with asyncio.timeout(CONFIRM_TIMEOUT_S):
                await wait_until(lambda: confirmed() or not seq.controlling)
            if not confirmed():
                raise OffboardRefusedError("control stopped during the switch to offboard")
        except asyncio.CancelledError:
            seq.disengage()
            raise
        except BaseException:
            seq.disengage()
            await self.hand_back("offboard entry failed")
            raise
        self.recorder.event(
            time.monotonic(),
            "mode",
            action="offboard",
            z_ref_m=z_ref_m,
            engage_thrust=info.thrust_norm,
            engage_thrust_source=info.source,
        )

    async def hand_back(self, reason: str) -> bool:
        """Stop commanding; if the autopilot is in the offboard mode the daemon commanded,
        switch it to hold. Returns whether hold was commanded."""
        was = self.sequencer.controlling
        self.sequencer.disengage()
        link = self.link
        own = link.authority.owned and link.state.flight_mode == "OFFBOARD"
        if not (was or own):
            return False
        self.recorder.event(
            time.monotonic(),
            "mode",
            action="handback",
            reason=reason,
            flight_mode=link.state.flight_mode,
            hold=own,
        )
        if not own:
            log.info(
                "handback (%s): flight mode %s is not the daemon's offboard; nothing commanded",
                reason,
                link.state.flight_mode,
            )
            return False
        try:
            async with asyncio.timeout(HANDBACK_TIMEOUT_S):
                await link.hold()
        except Exception as exc:
            log.warning("handing control back (%s) failed: %s", reason, exc)
        return True
