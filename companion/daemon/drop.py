"""``drop(mass)``: validation before anything moves, then the release and the 7.7 s window.

Order of the checks (the first failing one is the refusal code, nothing moves):

1. another command in progress → ``busy``;
2. mass finite and > 0 → else ``invalid_mass``; ≤ capacity → else ``mass_over_capacity``;
3. payload not yet released → else ``already_released`` (released, or a release pending from
   before a crash); the persisted payload state (:mod:`companion.daemon.state_store`) allows a
   drop → else ``payload_unknown`` (never confirmed attached);
4. no failsafe active → else ``failsafe``;
5. armed → ``not_armed``; the daemon is in control and the autopilot in offboard (GUIDED) →
   ``not_offboard``; hovering steadily within tolerance → ``not_hovering``;
6. the learning-filter method is known → ``invalid_argument``; for ``hybrid`` the learning
   signal is available → else ``unsupported`` (no provider) or ``invalid_mass`` (mass out of
   the predictor's range) — never a fake signal.

On acceptance (Algorithm 1): the learning signal is obtained first; ``release_pending`` is
persisted (if that write fails the drop is refused ``internal`` and nothing is sent, so a
restart can never release twice); if control was lost meanwhile nothing is armed, the payload
state is restored and the drop ends ``aborted``; else the flight sequencer arms the release: at
the next mocap sample, before its control step, it hands the release COMMAND_LONG to MAVSDK and
calls :meth:`ControlLaw.begin_drop`, so d̂_l plays from that very sample and the
``drop_command`` event carries that sample's time (the labels' k = 0 is the first DOB sample at
or after it: deterministic, as in the in-process flights; a pose received just before the
command but processed after it can no longer shift d̂_l by a sample). If no sample comes within
the stale-mocap timeout (+0.5 s) nothing is sent,
the payload state is restored and the drop ends ``aborted``. The ack is
awaited while the control loop keeps running (``released`` is persisted on an accepted ack; on
any other outcome the state stays ``release_pending``, never re-sent); the report is computed
with :func:`companion.metrics.compute_drop_metrics` when the window is complete.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.control.law import ControlLaw
from companion.daemon.busy import CommandSlot
from companion.daemon.control_loop import ControlLoop
from companion.daemon.failsafe import Failsafe
from companion.daemon.flight_vehicle import MavsdkFlightVehicle
from companion.daemon.hover import HoverDetector
from companion.daemon.payload import PayloadTracker
from companion.daemon.state_store import PayloadState, StateStoreError
from companion.daemon.vehicle_link import VehicleLink
from companion.errors import OutOfRangeError
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder
from companion.metrics import compute_drop_metrics
from companion.wire.mission import DobSetting, ReplyCode, aborted, refuse

__all__ = ["METHODS", "DropSequence", "LearningSignalSource"]

log = logging.getLogger(__name__)

METHODS = ("paper", "weighted", "lifted")
_DOB_SETTINGS = frozenset(d.value for d in DobSetting)


class LearningSignalSource(Protocol):
    """What the hybrid DOB needs: ``get(mass_kg, method) -> d_l`` (DOB-channel units, one
    value per sample from the release). May compute on demand; called in a worker thread."""

    def get(self, mass_kg: float, method: str) -> NDArray[np.float64]: ...


async def _first_set(*events: asyncio.Event) -> None:
    """Wait until one of ``events`` is set."""
    waits = [asyncio.ensure_future(e.wait()) for e in events]
    try:
        await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()


class DropSequence:
    """``drop(mass)`` of the mission API, given the daemon's parts."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        link: VehicleLink,
        vehicle: MavsdkFlightVehicle,
        sequencer: FlightSequencer,
        control: ControlLoop,
        failsafe: Failsafe,
        hover: HoverDetector,
        payload: PayloadTracker,
        slot: CommandSlot,
        recorder: FlightRecorder,
        learning: LearningSignalSource | None,
        log_path: Path | None,
    ) -> None:
        self.config = config
        self.link = link
        self.vehicle = vehicle
        self.sequencer = sequencer
        self.law: ControlLaw = sequencer.law
        self.control = control
        self.failsafe = failsafe
        self.hover = hover
        self.payload = payload
        self.slot = slot
        self.recorder = recorder
        self.learning = learning
        self.log_path = log_path

    def validate(self, mass_kg: Any, dob: str, method: str) -> dict[str, Any] | None:
        """The refusal for this request, or ``None`` if the drop may go ahead."""
        cfg = self.config
        if self.slot.busy:
            return refuse(ReplyCode.BUSY, f"{self.slot.busy} in progress")
        if isinstance(mass_kg, bool) or not isinstance(mass_kg, int | float):
            return refuse(
                ReplyCode.INVALID_MASS, f"mass_kg must be a number, got {type(mass_kg).__name__}"
            )
        m = float(mass_kg)
        if not math.isfinite(m) or m <= 0.0:
            return refuse(
                ReplyCode.INVALID_MASS, f"mass_kg must be finite and > 0, got {mass_kg!r}"
            )
        if m > cfg.payload.capacity_kg:
            return refuse(
                ReplyCode.MASS_OVER_CAPACITY,
                f"{m:g} kg exceeds the capacity {cfg.payload.capacity_kg:g} kg",
            )
        record = self.payload.record
        if self.payload.released or record.payload in (
            PayloadState.RELEASED,
            PayloadState.RELEASE_PENDING,
        ):
            return refuse(ReplyCode.ALREADY_RELEASED, "the payload has already been released")
        if not record.drop_allowed:
            return refuse(
                ReplyCode.PAYLOAD_UNKNOWN,
                f"no payload is confirmed attached ({record.reason or record.payload.value})",
            )
        if self.failsafe.reason is not None:
            return refuse(ReplyCode.FAILSAFE, f"failsafe active: {self.failsafe.reason}")
        st = self.link.state
        if not st.armed:
            return refuse(ReplyCode.NOT_ARMED, "the vehicle is not armed")
        if not self.sequencer.controlling or st.flight_mode != "OFFBOARD":
            return refuse(
                ReplyCode.NOT_OFFBOARD, f"not in offboard control (mode {st.flight_mode})"
            )
        if not self.hover.hovering:
            return refuse(
                ReplyCode.NOT_HOVERING, "the vehicle is not hovering steadily within tolerance"
            )
        if dob not in _DOB_SETTINGS:
            return refuse(ReplyCode.INVALID_ARGUMENT, f"unknown dob {dob!r}")
        if method not in METHODS:
            return refuse(ReplyCode.INVALID_ARGUMENT, f"unknown learning-filter method {method!r}")
        if dob == "hybrid" and self.learning is None:
            return refuse(
                ReplyCode.UNSUPPORTED,
                "hybrid DOB needs the learning-signal provider, which is unavailable",
            )
        return None

    def validate_again(self) -> dict[str, Any] | None:
        """State checks repeated after the (possibly slow) learning-signal computation."""
        if self.failsafe.reason is not None:
            return refuse(ReplyCode.FAILSAFE, f"failsafe active: {self.failsafe.reason}")
        if not self.sequencer.controlling or self.link.state.flight_mode != "OFFBOARD":
            return refuse(ReplyCode.NOT_OFFBOARD, "offboard control lost while preparing the drop")
        if not self.hover.hovering:
            return refuse(
                ReplyCode.NOT_HOVERING, "the vehicle stopped hovering while preparing the drop"
            )
        return None

    async def _learning_signal(
        self, mass_kg: float, method: str
    ) -> tuple[NDArray[np.float64] | None, dict[str, Any] | None]:
        source = self.learning
        assert source is not None
        get: Callable[[float, str], NDArray[np.float64]] = source.get
        try:
            d_l = await asyncio.get_running_loop().run_in_executor(None, get, mass_kg, method)
        except OutOfRangeError as exc:
            return None, refuse(
                ReplyCode.INVALID_MASS, f"no learning signal for {mass_kg:g} kg: {exc}"
            )
        except Exception as exc:
            log.exception("learning signal for %g kg (%s) failed", mass_kg, method)
            return None, refuse(ReplyCode.UNSUPPORTED, f"learning signal unavailable: {exc}")
        arr = np.asarray(d_l, dtype=float).ravel()
        if arr.size == 0 or not np.all(np.isfinite(arr)):
            return None, refuse(ReplyCode.UNSUPPORTED, "learning signal is empty or not finite")
        return arr, None

    async def run(
        self, mass_kg: Any, dob: DobSetting | None, method: str | None
    ) -> dict[str, Any]:
        """Validate and, if accepted, execute one drop; returns the reply dict. ``dob`` /
        ``method`` ``None``: the config's ``control.dob`` / ``control.method``."""
        meth = method or self.config.control.method
        dob = dob or self.config.control.dob
        refusal = self.validate(mass_kg, dob, meth)
        if refusal is not None:
            return refusal
        m = float(mass_kg)
        # Not cancellable: a land/abort preempting the drop is seen in the window wait below
        # (the payload-state writes and the release ack always finish).
        async with self.slot.hold("drop", cancellable=False):
            d_l: NDArray[np.float64] | None = None
            if dob == "hybrid":
                d_l, refusal = await self._learning_signal(m, meth)
                if refusal is not None:
                    return refusal
                refusal = self.validate_again()
                if refusal is not None:
                    return refusal
            return await self._release_and_record(m, dob, meth, d_l)

    async def _release_and_record(
        self, mass_kg: float, dob: DobSetting, method: str, d_l: NDArray[np.float64] | None
    ) -> dict[str, Any]:
        cfg = self.config
        law = self.law
        payload = self.payload
        previous = payload.record
        # The state file's writes fsync twice (file, directory): 90-130 ms were measured on the
        # event loop with two daemons writing at once, so they run in a worker thread while the
        # control loop keeps flying.
        try:  # persisted *before* the command: a crash from here on reads back as pending
            payload.record = await asyncio.to_thread(
                payload.store.record_release_pending, mass_kg=mass_kg
            )
        except (StateStoreError, ValueError) as exc:
            log.error("cannot persist release_pending (%s): release not sent", exc)
            return refuse(ReplyCode.INTERNAL, f"payload state could not be persisted: {exc}")
        self.control.window_done.clear()
        loop = asyncio.get_running_loop()
        fired: asyncio.Future[tuple[asyncio.Task[dict[str, Any]], float]] = loop.create_future()

        def released(t_s: float) -> None:
            # In the control loop at the pose of time t_s, right after the command was handed to
            # MAVSDK and the law's drop began, before that pose's control step.
            task = self.vehicle.release_ack
            assert task is not None
            payload.released = True
            self.recorder.event(
                t_s,
                "drop_command",
                mass_kg=mass_kg,
                dob=dob,
                method=method,
                release=cfg.payload.release.method,
                d_l_samples=0 if d_l is None else int(d_l.size),
                sent_t_s=time.monotonic(),
            )
            fired.set_result((task, t_s))

        # Control may have been lost while the state file was written: then nothing is armed.
        lost = self.validate_again()
        if lost is None:
            self.sequencer.arm_release(d_l=d_l, dob=dob, on_release=released)
            try:
                await asyncio.wait({fired}, timeout=cfg.failsafe.stale_mocap_timeout_s + 0.5)
            finally:
                if not fired.done():  # not taken by the control loop: never send it later
                    self.sequencer.cancel_release()
        if not fired.done():  # no control sample (or no control): nothing was sent
            fired.cancel()
            with contextlib.suppress(StateStoreError, ValueError):
                payload.record = await asyncio.to_thread(payload.store.save, previous)
            why = "no control sample within the mocap timeout" if lost is None else lost["error"]
            log.error("release not sent: %s", why)
            return aborted(f"{why}: release not sent")
        ack_task, t_release_s = fired.result()
        missed_at_release = law.missed_samples
        log.info("release sent: %g kg, dob=%s, method=%s", mass_kg, dob, method)
        try:
            ack = await ack_task
        except Exception as exc:
            ack = {"error": str(exc)}
        result = ack.get("result")
        self.recorder.event(time.monotonic(), "release_ack", result=result, ack=ack)
        if result != 0:
            # Stays release_pending: the payload may or may not have gone; never re-sent.
            log.error("release not acknowledged as accepted: %s", ack)
        else:
            try:
                payload.record = await asyncio.to_thread(
                    payload.store.record_released, mass_kg=mass_kg, source="vehicle"
                )
            except (StateStoreError, ValueError) as exc:  # pending is on disk: still no re-send
                log.error("cannot persist released (%s); the state file says release_pending", exc)
        try:
            async with asyncio.timeout(cfg.payload.window_s + 3.0):
                while not law.drop_window_done:
                    if self.failsafe.reason is not None or self.slot.preempted.is_set():
                        break
                    self.control.window_done.clear()
                    await _first_set(
                        self.control.window_done, self.slot.preempted, self.failsafe.triggered
                    )
        except TimeoutError:
            pass
        report: dict[str, Any] = {
            "accepted": True,
            "mass_kg": mass_kg,
            "dob": dob,
            "method": method,
            "log": str(self.log_path) if self.log_path else None,
            "release_result": result,
        }
        if not law.drop_window_done:
            why = self.failsafe.reason
            if self.slot.preempted_by is not None:
                why = f"preempted by {self.slot.preempted_by}"
            report.update(
                completed=False,
                code=ReplyCode.ABORTED,
                error=f"window incomplete ({why})",
            )
        else:
            w = law.drop_window()
            try:
                met = compute_drop_metrics(
                    w.t_s, w.z_m, w.z_ref_m, t_release_s, cfg.payload.window_s, 1.0 / law.dt_s
                )
                report.update(
                    completed=result == 0,
                    code=ReplyCode.OK if result == 0 else ReplyCode.ABORTED,
                    error=None if result == 0 else f"release ack result {result}",
                    l2_m=met.l2_m,
                    max_dev_m=met.max_dev_m,
                    ss_err_m=met.ss_err_m,
                    n_samples=met.n_samples,
                    # loop health over the window: mocap frames the loop never saw, and the
                    # longest time between two control samples
                    missed_samples=law.missed_samples - missed_at_release,
                    max_sample_gap_s=float(np.max(np.diff(w.t_s))) if w.t_s.size > 1 else None,
                )
            except ValueError as exc:
                report.update(completed=False, code=ReplyCode.ABORTED, error=f"metrics: {exc}")
        self.recorder.report(report)
        return report
