"""The mission API's command handlers: takeoff, goto, drop (:mod:`companion.daemon.drop`),
identify (:mod:`companion.daemon.identification`), land, abort and status.

Authority (the autopilot and the pilot always win):

* ``land`` and ``abort`` are never refused. They preempt whatever runs (``takeoff``, ``goto``,
  ``drop``, an earlier ``land``: :meth:`CommandSlot.preempt`), which replies ``aborted``.
  ``land`` stops commanding and tells the autopilot to land, whatever its mode: it is the
  operator's explicit request. ``abort`` stops commanding and, only if the autopilot is in a
  mode the daemon commanded (its offboard, its take-off, its land), switches it to hold;
  otherwise it sends nothing (the autopilot or the pilot already has the vehicle).
* ``takeoff`` on the ground arms and climbs, then takes control in offboard. ``takeoff`` in
  the air takes control only if the flight mode is the daemon's: it is in control already, or
  the autopilot is still in the hold the daemon handed back to (after ``abort``, a stale-mocap
  handback, a take-off that ended in hold). After a mode the daemon did not command (a battery
  or geofence LAND/RTL, the offboard-loss failsafe after a lost link, an RC switch to
  POSCTL/ALTCTL, a ground station's HOLD) it is refused ``not_offboard``: re-entering offboard
  from there would override the autopilot's or the pilot's decision. The one exception is
  explicit: ``take_control: true`` takes control from the autopilot's position hold
  (``HOLD``) whoever chose it (a daemon restarted in flight; the hold after a lost link, once
  the operator has checked the vehicle) — never from LAND, RTL or a pilot's mode. Otherwise
  the ways on are ``land``, or the pilot flies and lands.
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import CompanionConfig
from companion.daemon import preflight
from companion.daemon.busy import CommandSlot, PreemptedError
from companion.daemon.control_loop import ControlLoop
from companion.daemon.disk import disk_refusal
from companion.daemon.drop import DropSequence
from companion.daemon.failsafe import Failsafe
from companion.daemon.hover import HoverDetector
from companion.daemon.identification import IdentificationFlight
from companion.daemon.mocap_input import MocapInput
from companion.daemon.offboard import OffboardEntry, OffboardRefusedError
from companion.daemon.payload import PayloadTracker
from companion.daemon.vehicle_link import VehicleLink
from companion.daemon.watchdog import Watchdog
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder
from companion.tasks import wait_until
from companion.wire.mission import (
    AbortRequest,
    DropRequest,
    GotoRequest,
    IdentifyRequest,
    LandRequest,
    ReplyCode,
    StatusRequest,
    TakeoffRequest,
    aborted,
    refuse,
)

__all__ = ["MissionCommands"]

log = logging.getLogger(__name__)

#: How long ``land`` waits for a preempted drop to finish (its release ack) before it reports.
_PREEMPTED_WAIT_S = 10.0
_OK: dict[str, Any] = {"accepted": True, "completed": True, "code": ReplyCode.OK, "error": None}


class MissionCommands:
    """The handler of :class:`~companion.daemon.mission_api.MissionApiServer`."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        link: VehicleLink,
        mocap: MocapInput,
        sequencer: FlightSequencer,
        offboard: OffboardEntry,
        control: ControlLoop,
        failsafe: Failsafe,
        hover: HoverDetector,
        payload: PayloadTracker,
        slot: CommandSlot,
        drops: DropSequence,
        identification: IdentificationFlight,
        watchdog: Watchdog,
        recorder: FlightRecorder,
        log_path: Path | None,
        preflight_findings: list[preflight.Finding],
    ) -> None:
        self.config = config
        self.link = link
        self.mocap = mocap
        self.sequencer = sequencer
        self.law = sequencer.law
        self.offboard = offboard
        self.control = control
        self.failsafe = failsafe
        self.hover = hover
        self.payload = payload
        self.slot = slot
        self.drops = drops
        self.identification = identification
        self.watchdog = watchdog
        self.recorder = recorder
        self.log_path = log_path
        #: What the connect-time checks of the autopilot's set-up found.
        self.preflight_findings = preflight_findings
        #: Mocap altitude of the take-off point (m): ``alt_m`` is measured from here.
        self.z_ground_m = 0.0

    # ------------------------------------------------------------------ predicates
    def _above(self, z_m: float) -> bool:
        lp = self.mocap.latest
        return lp is not None and lp.pose.z_m >= z_m

    def _mocap_fresh(self) -> bool:
        return self.mocap.age_s() <= self.config.failsafe.stale_mocap_timeout_s

    def _near(self, z_m: float, tol_m: float, max_speed_m_s: float) -> bool:
        lp = self.mocap.latest
        return (
            lp is not None
            and abs(lp.pose.z_m - z_m) <= tol_m
            and abs(self.hover.vz_m_s) <= max_speed_m_s
            and self._mocap_fresh()
        )

    # ------------------------------------------------------------------ commands
    async def takeoff(self, req: TakeoffRequest) -> dict[str, Any]:
        if self.slot.busy:
            return refuse(ReplyCode.BUSY, f"{self.slot.busy} in progress")
        if not self._mocap_fresh():
            return refuse(ReplyCode.FAILSAFE, "no fresh mocap pose")
        if not self.link.link_up:
            return refuse(ReplyCode.FAILSAFE, "MAVLink link down")
        if preflight.has_errors(self.preflight_findings):
            return refuse(
                ReplyCode.PREFLIGHT,
                preflight.format_findings(preflight.errors(self.preflight_findings)),
            )
        full = disk_refusal(self.config)
        if full is not None:
            return full
        st = self.link.state
        on_ground = not st.armed or st.landed_state == "ON_GROUND"
        if not on_ground and not self._may_take_control():
            if not (req.take_control and st.flight_mode == "HOLD"):
                auth = self.link.authority
                hint = " (take_control takes it from HOLD)" if st.flight_mode == "HOLD" else ""
                return refuse(
                    ReplyCode.NOT_OFFBOARD,
                    f"in the air in {st.flight_mode}, a mode the daemon did not command"
                    + (f" (it yielded to {auth.overridden_by})" if auth.overridden_by else "")
                    + f": control is not taken back{hint}; land, or let the pilot fly",
                )
            self.link.authority.claim()
            self.recorder.event(time.monotonic(), "mode", action="take_control", flight_mode="HOLD")
        try:
            async with self.slot.hold("takeoff"):
                return await self._takeoff(req, on_ground=on_ground)
        except PreemptedError as exc:
            return aborted(str(exc))

    def _may_take_control(self) -> bool:
        """In the air: the daemon commands already, or the autopilot is in the mode the daemon
        handed back to (or commanded) with no other mode in between."""
        if self.sequencer.controlling and self.failsafe.reason is None:
            return True
        return self.link.authority.owned

    async def _takeoff(self, req: TakeoffRequest, *, on_ground: bool) -> dict[str, Any]:
        h = self.config.hover
        try:
            async with asyncio.timeout(h.takeoff_timeout_s):
                st = self.link.state
                if on_ground:
                    assert self.mocap.latest is not None
                    self.z_ground_m = self.mocap.latest.pose.z_m
                    await self.link.arm()
                    await self.link.takeoff(req.alt_m)
                    target = self.z_ground_m + req.alt_m - 0.1
                    await wait_until(lambda: self._above(target) and st.landed_state == "IN_AIR")
                    # The autopilot's climb has ended: at the altitude, no longer moving.
                    z_alt = self.z_ground_m + req.alt_m
                    await wait_until(lambda: self._near(z_alt, h.tolerance_m, h.max_speed_m_s))
                    if not self._may_take_control():  # the autopilot or pilot took over
                        return aborted(
                            f"flight mode {st.flight_mode} not commanded by the daemon: "
                            "control not taken"
                        )
                self.failsafe.clear()
                await self.offboard.enter(self.z_ground_m + req.alt_m)
                if h.settle_s > 0.0:
                    await asyncio.sleep(h.settle_s)
                await wait_until(lambda: self.hover.hovering)
        except OffboardRefusedError as exc:
            return aborted(f"offboard refused: {exc}")
        except TimeoutError:
            return aborted("takeoff did not settle in time")
        except Exception as exc:
            log.exception("takeoff failed")
            return aborted(f"takeoff failed: {exc}")
        return dict(_OK)

    async def drop(self, req: DropRequest) -> dict[str, Any]:
        return await self.drops.run(req.mass_kg, req.dob, req.method)

    async def identify(self, req: IdentifyRequest) -> dict[str, Any]:
        return await self.identification.run(req)

    async def goto(self, req: GotoRequest) -> dict[str, Any]:
        """Fly to ``(x_m, y_m)`` (mocap frame) at ``alt_m`` above the take-off point.

        The hold point moves along a straight line at ``hover.goto_speed_m_s`` (a ramp, so the
        baseline controller is never handed a step), then the vehicle must hover steadily at
        the goal within ``hover.tolerance_m`` in xy and z.
        """
        if self.slot.busy:
            return refuse(ReplyCode.BUSY, f"{self.slot.busy} in progress")
        if not self.sequencer.controlling or self.failsafe.reason is not None:
            return refuse(
                ReplyCode.NOT_OFFBOARD, "goto needs the daemon in control (take off first)"
            )
        try:
            async with self.slot.hold("goto"):
                return await self._goto(req)
        except PreemptedError as exc:
            return aborted(str(exc))

    async def _goto(self, req: GotoRequest) -> dict[str, Any]:
        h, law = self.config.hover, self.law
        x0, y0 = law.reference_xy_m
        z0 = law.z_ref_m
        z1 = z0 if req.alt_m is None else self.z_ground_m + req.alt_m
        dist_m = math.dist((x0, y0, z0), (req.x_m, req.y_m, z1))
        duration_s = dist_m / h.goto_speed_m_s
        try:
            async with asyncio.timeout(duration_s + h.takeoff_timeout_s):
                t0 = time.monotonic()
                while True:
                    elapsed = (time.monotonic() - t0) / duration_s if duration_s > 0 else 1.0
                    f = min(1.0, elapsed)
                    law.set_reference(
                        z_ref_m=z0 + f * (z1 - z0),
                        x_m=x0 + f * (req.x_m - x0),
                        y_m=y0 + f * (req.y_m - y0),
                        yaw_deg=law.yaw_deg,
                    )
                    if f >= 1.0:
                        break
                    await asyncio.sleep(0.02)
                    if self.failsafe.reason is not None or not self.sequencer.controlling:
                        return aborted("control lost during goto")

                def arrived() -> bool:
                    lp = self.mocap.latest
                    return (
                        lp is not None
                        and self.hover.hovering
                        and math.hypot(lp.pose.x_m - req.x_m, lp.pose.y_m - req.y_m)
                        <= h.tolerance_m
                    )

                await wait_until(arrived)
        except TimeoutError:
            return aborted("goto did not arrive in time")
        self.recorder.event(time.monotonic(), "mode", action="goto", x_m=req.x_m, y_m=req.y_m)
        return dict(_OK)

    async def land(self, req: LandRequest) -> dict[str, Any]:
        """Never refused: preempts any running command, stops commanding and tells the
        autopilot to land at once; replies once it reports the vehicle on the ground."""
        preempted = await self.slot.preempt("land")
        self.sequencer.disengage()
        self.failsafe.clear()
        try:
            await self.link.land()
        except Exception as exc:
            log.exception("land failed")
            return aborted(f"land failed: {exc}")
        self.recorder.event(time.monotonic(), "mode", action="land", preempted=preempted)
        try:
            # A preempted drop still finishes its release ack: wait for the slot meanwhile.
            async with self.slot.hold("land", wait_s=_PREEMPTED_WAIT_S):
                async with asyncio.timeout(self.config.hover.takeoff_timeout_s):
                    await wait_until(lambda: self.link.state.landed_state == "ON_GROUND")
        except PreemptedError as exc:
            return aborted(str(exc))
        except TimeoutError:
            return aborted("not on the ground in time")
        except RuntimeError as exc:  # the preempted command did not end in time
            return aborted(f"landing, but {exc}")
        return dict(_OK)

    async def abort(self, req: AbortRequest) -> dict[str, Any]:
        """Never refused: preempts any running command and hands control back now. The
        autopilot is switched to hold only if its mode is the daemon's (see the module
        docstring); otherwise nothing is sent."""
        preempted = await self.slot.preempt("abort")
        was = self.sequencer.controlling
        self.sequencer.disengage()
        self.failsafe.clear()
        link = self.link
        mode = link.state.flight_mode
        own = link.authority.owned
        hold = own and link.state.armed and link.state.landed_state != "ON_GROUND"
        self.recorder.event(
            time.monotonic(),
            "mode",
            action="abort",
            preempted=preempted,
            was_controlling=was,
            flight_mode=mode,
            hold=hold,
        )
        if hold:
            try:
                async with asyncio.timeout(self.config.hover.takeoff_timeout_s):
                    await link.hold()
            except Exception as exc:
                log.error("abort: hold failed: %s", exc)
                return aborted(f"control stopped; hold failed: {exc}")
        return {
            **_OK,
            "preempted": preempted,
            "flight_mode": mode,
            "hold_commanded": hold,
        }

    async def status(self, req: StatusRequest) -> dict[str, Any]:
        link, st = self.link, self.link.state
        lp = self.mocap.latest
        return {
            "accepted": True,
            "completed": True,
            "code": ReplyCode.OK,
            "armed": st.armed,
            "flight_mode": st.flight_mode,
            "landed_state": st.landed_state,
            "alt_m": None if lp is None else lp.pose.z_m - self.z_ground_m,
            "hovering": self.hover.hovering,
            "payload_released": self.payload.released,
            "payload_state": self.payload.record.payload.value,
            "failsafe": self.failsafe.reason,
            "log": str(self.log_path) if self.log_path else None,
            "controlling": self.sequencer.controlling,
            "busy": self.slot.busy,
            "mode_owned": link.authority.owned,
            "mode_overridden_by": link.authority.overridden_by,
            "mode": self.config.control.mode,
            "dob": self.law.dob_mode,
            "autopilot": link.autopilot,
            "hover_thrust": link.hover_thrust,
            "link_up": link.link_up,
            "reconnects": link.reconnects,
            "mocap_age_s": None if lp is None else self.mocap.age_s(),
            "mocap": self.mocap.stats(),
            "samples": self.control.samples,
            "missed_samples": self.law.missed_samples,
            "caught_up_samples": self.control.caught_up_samples,
            "max_sample_gap_s": self.control.max_sample_gap_s,
            "setpoints_sent": link.setpoints_sent,
            "vision_sent": link.vision_sent,
            "vision_restamped": link.vision_restamped,
            "preflight": [f.to_json() for f in self.preflight_findings],
            "torch_loaded": "torch" in sys.modules,
            "loop_iterations": self.control.loop_iterations,
            "watchdog": {
                "enabled": self.watchdog.enabled,
                "pings_sent": self.watchdog.pings_sent,
                "pings_withheld": self.watchdog.pings_withheld,
            },
            "autopilot_thrust": link.autopilot_thrust,
            "learning": self._learning_status(),
        }

    def _learning_status(self) -> dict[str, Any]:
        """The hybrid DOB's learning source: usable or why not, and the refinements per mass."""
        src = self.drops.learning
        if src is None:
            return {"available": False, "refusal": "no learning-signal provider"}
        return {
            "available": src.refusal() is None,
            "refusal": src.refusal(),
            "refine_after_drop": self.config.predictor.refine_after_drop,
            "refinements": src.refinements(),
            "last_refinements": self.drops.refinement_log[-5:],
        }
