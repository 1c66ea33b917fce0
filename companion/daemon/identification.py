"""``identify``: fly an identification excitation from a steady hover and log it.

Checks, in order (the first failing one is the refusal, nothing moves): another command in
progress → ``busy``; the amplitude within ``[identify]`` ``max_*_amplitude`` of the mode →
``invalid_argument``; no failsafe → ``failsafe``; armed → ``not_armed``; the daemon in control
and the autopilot in offboard → ``not_offboard``; hovering steadily → ``not_hovering``.

Then the excitation r(k) (:func:`companion.control.excitation.excitation_signal`) is handed to
the flight sequencer (:meth:`FlightSequencer.inject`): the control loop adds it, one sample per
mocap frame, to the command of the configured actuation mode as the control law's known input
(thrust: the collective thrust deviation around C's output; position: the altitude setpoint),
so the running DOB neither cancels it nor stops rejecting the real disturbance, and its
estimate is logged on ``/dob`` as in any flight. Each excited sample is logged on
``/excitation`` (``r``, applied ``u``, ``z_m``, ``u_a1``) between two ``identify`` events
(``action`` ``start``, with the mode, signal, amplitude, sample time and hover thrust, and
``end``, with the samples flown, the largest excursion and why it stopped early, if it did).

The excitation stops early (reply ``aborted``, figures included) when the altitude leaves
``z_ref ± identify.max_excursion_m``, on any failsafe or loss of control (the failsafe's
own handling flies the vehicle; nothing here overrides it), on ``land`` (which stops it and
then lands), or when the samples stop coming.
"""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path
from typing import Any

from companion.config import CompanionConfig
from companion.control.excitation import ExcitationConfig, excitation_signal
from companion.daemon.busy import CommandSlot, PreemptedError
from companion.daemon.failsafe import Failsafe
from companion.daemon.hover import HoverDetector
from companion.daemon.readiness import in_control_refusal
from companion.daemon.vehicle_link import VehicleLink
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder
from companion.wire.mission import IdentifyRequest, ReplyCode, aborted, refuse

__all__ = ["IdentificationFlight"]

log = logging.getLogger(__name__)

#: How often the handler looks at the injection's progress and the failsafe, s.
_POLL_S = 0.02


class IdentificationFlight:
    """``identify`` of the mission API, given the daemon's parts."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        link: VehicleLink,
        sequencer: FlightSequencer,
        failsafe: Failsafe,
        hover: HoverDetector,
        slot: CommandSlot,
        recorder: FlightRecorder,
        log_path: Path | None,
    ) -> None:
        self.config = config
        self.link = link
        self.sequencer = sequencer
        self.failsafe = failsafe
        self.hover = hover
        self.slot = slot
        self.recorder = recorder
        self.log_path = log_path

    def _amplitude(self, req: IdentifyRequest) -> tuple[float, float]:
        """(requested or default amplitude, the mode's maximum)."""
        c, mode = self.config.identify, self.config.control.mode
        if mode == "thrust":
            return req.amplitude or c.thrust_amplitude, c.max_thrust_amplitude
        return req.amplitude or c.position_amplitude_m, c.max_position_amplitude_m

    def validate(self, req: IdentifyRequest) -> dict[str, Any] | None:
        """The refusal for this request, or ``None`` if the excitation may start."""
        if self.slot.busy:
            return refuse(ReplyCode.BUSY, f"{self.slot.busy} in progress")
        amp, max_amp = self._amplitude(req)
        if amp > max_amp:
            unit = "" if self.config.control.mode == "thrust" else " m"
            return refuse(
                ReplyCode.INVALID_ARGUMENT,
                f"amplitude {amp:g}{unit} exceeds identify.max_"
                f"{'thrust_amplitude' if unit == '' else 'position_amplitude_m'} = {max_amp:g}",
            )
        refusal = in_control_refusal(
            failsafe=self.failsafe, link=self.link, sequencer=self.sequencer
        )
        if refusal is not None:
            return refusal
        if not self.hover.hovering:
            return refuse(
                ReplyCode.NOT_HOVERING, "the vehicle is not hovering steadily within tolerance"
            )
        return None

    async def run(self, req: IdentifyRequest) -> dict[str, Any]:
        """Validate and, if accepted, fly the excitation; returns the reply dict."""
        refusal = self.validate(req)
        if refusal is not None:
            return refusal
        cfg = self.config
        ic = cfg.identify
        mode = cfg.control.mode
        dt_s = cfg.control.sample_time_s
        amp, _ = self._amplitude(req)
        signal = req.signal or ic.signal
        duration_s = req.duration_s or ic.duration_s
        excitation = ExcitationConfig(
            signal=signal,
            amplitude=amp,
            duration_s=duration_s,
            prbs_max_hold=ic.prbs_max_hold,
            seed=time.time_ns() % (2**31),
        )
        r = excitation_signal(excitation, mode, dt_s)
        seq = self.sequencer
        law = seq.law
        figures: dict[str, Any] = {
            "log": str(self.log_path) if self.log_path else None,
            "mode": str(mode),
            "signal": signal,
            "dob": str(law.dob_mode),
            "amplitude": amp,
            "samples_planned": int(r.size),
            "excursion_limit_m": ic.max_excursion_m,
        }
        try:
            async with self.slot.hold("identify"):
                self.recorder.excitation_start(
                    time.monotonic(),
                    mode=str(mode),
                    signal=signal,
                    amplitude=amp,
                    duration_s=duration_s,
                    samples=int(r.size),
                    sample_time_s=dt_s,
                    hover_thrust=self.link.hover_thrust,
                    dob=str(law.dob_mode),
                    z_ref_m=law.z_ref_m,
                    max_excursion_m=ic.max_excursion_m,
                    seed=excitation.seed,
                )
                log.info(
                    "identify: %s excitation, ±%g, %.1f s (%d samples), %s mode, DOB %s",
                    signal,
                    amp,
                    duration_s,
                    r.size,
                    mode,
                    law.dob_mode,
                )
                seq.inject(r, max_excursion_m=ic.max_excursion_m)
                try:
                    await self._wait()
                finally:
                    seq.stop_injection("the identify command ended")  # cancelled: stop exciting
                    st = seq.injection
                    assert st is not None
                    stopped = st.aborted
                    if stopped is not None and self.failsafe.reason is not None:
                        stopped = f"{stopped} (failsafe {self.failsafe.reason})"
                    figures.update(
                        samples=st.samples,
                        duration_s=st.samples * dt_s,
                        max_excursion_m=st.excursion_m,
                    )
                    self.recorder.excitation_end(
                        time.monotonic(),
                        samples=st.samples,
                        max_excursion_m=st.excursion_m,
                        aborted=stopped,
                    )
                figures["settled"] = await self._settle() if stopped is None else False
        except PreemptedError as exc:  # land or abort: the finally above stopped it
            return {**aborted(str(exc)), **figures}
        if stopped is not None:
            log.warning("identify: stopped after %d samples: %s", st.samples, stopped)
            return {**aborted(f"excitation stopped: {stopped}"), **figures}
        return {"accepted": True, "completed": True, "code": ReplyCode.OK, "error": None, **figures}

    async def _settle(self) -> bool:
        """Wait (up to ``identify.settle_timeout_s``) for the steady hover after the
        excitation; whether it came. Stops early on a failsafe or a loss of control."""
        deadline = time.monotonic() + self.config.identify.settle_timeout_s
        while not self.hover.hovering:
            if (
                time.monotonic() >= deadline
                or self.failsafe.reason is not None
                or not self.sequencer.controlling
            ):
                return False
            await asyncio.sleep(_POLL_S)
        return True

    async def _wait(self) -> None:
        """Until the injection ends; stops it on a failsafe, a loss of control, or when the
        samples stop coming (no progress for the stale-mocap timeout)."""
        seq = self.sequencer
        stall_s = self.config.failsafe.stale_mocap_timeout_s + 0.5
        last_k, last_t = -1, time.monotonic()
        while not seq.injection_done:
            if self.failsafe.reason is not None:
                seq.stop_injection(f"failsafe {self.failsafe.reason}")
                return
            if not seq.controlling:
                seq.stop_injection("control lost")
                return
            st = seq.injection
            now = time.monotonic()
            if st is not None and st.samples != last_k:
                last_k, last_t = st.samples, now
            elif now - last_t > stall_s:
                seq.stop_injection(f"no control samples for {now - last_t:.1f} s")
                return
            await asyncio.sleep(_POLL_S)
