"""``drop(mass)``: validation before anything moves, then the release and the 7.7 s window.

Order of the checks (the first failing one is the refusal code, nothing moves):

1. another command in progress → ``busy``;
2. mass finite and > 0 → else ``invalid_mass``; ≤ capacity → else ``mass_over_capacity``;
3. payload not yet released → else ``already_released`` (released, or a release pending from
   before a crash); the persisted payload state (:mod:`companion.daemon.state_store`) allows a
   drop → else ``payload_unknown`` (never confirmed attached); the log and state directories
   have ``log.min_free_mb`` free → else ``disk_full`` (:mod:`companion.daemon.disk`);
4. no failsafe active → else ``failsafe``;
5. armed → ``not_armed``; the daemon is in control and the autopilot in offboard (GUIDED) →
   ``not_offboard``;
6. the DOB setting and the learning-filter method are known → ``invalid_argument``; for
   ``hybrid``: a learning-signal provider whose predictor, signals and design belong together
   (mode, design hash, weights, signal key; :meth:`LearningSignalSource.refusal`) → else
   ``unsupported`` naming the mismatch; the measured mocap rate within
   ``control.sample_rate_tolerance`` of the design's 1/Ts → else ``rate_mismatch`` (the DOB
   and d̂_l are discrete-time at Ts; an unmeasured rate is refused too);
7. then the drop waits up to ``hover.drop_wait_s`` for a steady hover → else ``not_hovering``
   (without holding the command slot: a ``land`` meanwhile is served, and the drop then ends
   ``not_offboard``, or ``busy`` if another command took the slot). A requested DOB that
   differs from the running one is switched in that hover, holding the slot (``none`` →
   ``standard``/``hybrid`` starts the observer at zero state; switching it off hands its
   estimate to C's integrator in thrust mode and fades it out over ``hover.dob_switch_ramp_s``
   in position mode), and the hover must be steady again (``hover.steady_s``) before the
   release: the release never coincides with a DOB switch. The hybrid DOB hovers as the
   standard one (they share the observer); only d̂_l starts at the release;
8. for ``hybrid`` the learning signal is obtained → else ``invalid_mass`` (mass out of the
   predictor's range) or ``unsupported`` — never a fake signal.

The reply says what ran: ``dob`` (the DOB of the release), ``dob_before`` (the one running
when the drop was requested), ``hover_wait_s`` and ``dob_switch_s``.

With ``predictor.refine_after_drop``, a completed hybrid drop hands its window to the learning
source's ``after_drop`` in a worker thread (never on the control loop); the next drop waits for
that refinement before it reads its signal.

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
the payload state is restored and the drop ends ``aborted``.

After the send, the release is supervised
(:class:`~companion.flight.release_check.ReleaseSupervisor`) while the control loop keeps
flying: its ack, and the physics — the DOB's estimate must step by the payload's weight within
``payload.release_check.delay_s`` (1 s). The reply and the ``release_check`` event say
``release_confirmed``, ``release_unconfirmed`` or ``mass_mismatch``; the code is ``ok``,
``release_refused`` (NACK, or no ack within ``payload.release.ack_timeout_s``),
``release_unconfirmed`` or ``mass_mismatch``. The payload state follows the supervisor's table
(refused and nothing fell → ``attached`` again; accepted and the weight left → ``released``;
anything doubtful stays ``release_pending``, never re-sent). The report's metrics come from
:func:`companion.metrics.compute_drop_metrics` when the window is complete; a refused or
unconfirmed release replies as soon as its verdict is in.

When d̂_l starts. It starts with the command, at the sample the release is sent, and is cut
the moment the release turns out refused, unanswered or unconfirmed. Starting it on the ack
instead would be too late to be of use: PX4's payload deliverer answers DO_GRIPPER with
IN_PROGRESS and only acks ACCEPTED after PD_GRIPPER_TO (1 s by default) plus the link's
latency, while the payload leaves within ~50 ms of the command — the
learning signal is designed for exactly those first seconds (the labels' k = 0 is the command's
sample). And an accepted ack proves nothing (PX4 acks DO_GRIPPER after PD_GRIPPER_TO even with
no gripper mapped), so the ack cannot be the start condition anyway; what it can do is refuse,
and a refusal (immediate, as PX4 answers UNSUPPORTED/DENIED at once) stops d̂_l before the next
control sample. The price: a release that is accepted but never happens plays d̂_l until the
physics check at 1 s finds nothing fell.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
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
from companion.daemon.disk import disk_refusal
from companion.daemon.failsafe import Failsafe
from companion.daemon.flight_vehicle import MavsdkFlightVehicle
from companion.daemon.hover import HoverDetector
from companion.daemon.payload import PayloadTracker
from companion.daemon.readiness import in_control_refusal
from companion.daemon.state_store import PayloadState, StateStoreError
from companion.daemon.state_store import VehicleState as PayloadRecord
from companion.daemon.vehicle_link import VehicleLink
from companion.errors import OutOfRangeError
from companion.flight.release_check import PayloadAfter, ReleaseOutcome, ReleaseSupervisor
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.recorder import FlightRecorder
from companion.metrics import compute_drop_metrics
from companion.tasks import wait_until
from companion.wire.mission import DobSetting, ReplyCode, aborted, refuse

__all__ = ["METHODS", "DropSequence", "LearningSignalSource"]

log = logging.getLogger(__name__)

METHODS = ("paper", "weighted", "lifted")
_DOB_SETTINGS = frozenset(d.value for d in DobSetting)
#: How often the drop sequence looks at the ack and the physics check, s (the ack itself is
#: acted on at once, by a callback).
_SUPERVISE_PERIOD_S = 0.02


class LearningSignalSource(Protocol):
    """What the hybrid DOB needs: ``get(mass_kg, method) -> d_l`` (DOB-channel units, one
    value per sample from the release). May compute on demand; called in a worker thread.
    ``refusal()``: why hybrid drops cannot fly now (cheap, on the event loop), or ``None``.
    ``after_drop(...)``: refine from a completed hybrid drop's window (worker thread).
    ``refinements()``: per-mass refinement summaries for ``status``."""

    def get(self, mass_kg: float, method: str) -> NDArray[np.float64]: ...

    def refusal(self) -> str | None: ...

    def after_drop(
        self,
        mass_kg: float,
        method: str | None,
        *,
        t_s: NDArray[np.float64],
        z_m: NDArray[np.float64],
        z_ref_m: NDArray[np.float64],
        t_release_s: float,
        l2_m: float,
    ) -> dict[str, Any] | None: ...

    def refinements(self, method: str | None = None) -> list[dict[str, Any]]: ...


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
        rate_hz: Callable[[], float] | None = None,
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
        #: The measured mocap rate (``MocapInput.rate_hz``: accepted frames over the last
        #: second, NaN until known); ``None``: not measured, no rate check.
        self.rate_hz = rate_hz
        #: The refinement of the last hybrid drop, running in a worker thread.
        self._refining: asyncio.Future[dict[str, Any] | None] | None = None
        #: Per refined drop: what ``after_drop`` returned (or the error), newest last.
        self.refinement_log: list[dict[str, Any]] = []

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
        full = disk_refusal(cfg)  # the drop writes the state file and its log
        if full is not None:
            return full
        refusal = in_control_refusal(
            failsafe=self.failsafe, link=self.link, sequencer=self.sequencer
        )
        if refusal is not None:
            return refusal
        if dob not in _DOB_SETTINGS:
            return refuse(ReplyCode.INVALID_ARGUMENT, f"unknown dob {dob!r}")
        if method not in METHODS:
            return refuse(ReplyCode.INVALID_ARGUMENT, f"unknown learning-filter method {method!r}")
        if dob == "hybrid":
            return self._hybrid_refusal()
        return None

    def _hybrid_refusal(self) -> dict[str, Any] | None:
        if self.learning is None:
            return refuse(
                ReplyCode.UNSUPPORTED,
                "hybrid DOB needs the learning-signal provider, which is unavailable",
            )
        why = self.learning.refusal()
        if why is not None:
            return refuse(ReplyCode.UNSUPPORTED, f"hybrid DOB unavailable: {why}")
        if self.rate_hz is not None:
            want_hz = 1.0 / self.law.dt_s
            tol = self.config.control.sample_rate_tolerance
            have_hz = float(self.rate_hz())
            if not math.isfinite(have_hz):
                return refuse(
                    ReplyCode.RATE_MISMATCH,
                    f"the mocap rate is not measured yet; the DOB design needs {want_hz:g} Hz",
                )
            if abs(have_hz - want_hz) > tol * want_hz:
                return refuse(
                    ReplyCode.RATE_MISMATCH,
                    f"mocap arrives at {have_hz:.1f} Hz, the DOB design's sample time "
                    f"{self.law.dt_s:g} s needs {want_hz:g} Hz (± {100 * tol:g} %)",
                )
        return None

    def _in_control(self) -> dict[str, Any] | None:
        if self.failsafe.reason is not None:
            return refuse(ReplyCode.FAILSAFE, f"failsafe active: {self.failsafe.reason}")
        if not self.sequencer.controlling or self.link.state.flight_mode != "OFFBOARD":
            return refuse(ReplyCode.NOT_OFFBOARD, "offboard control lost while preparing the drop")
        return None

    async def _wait_hover(self, timeout_s: float) -> dict[str, Any] | None:
        """Wait up to ``timeout_s`` for a steady hover; the refusal if none came (or control
        was lost meanwhile)."""
        try:
            async with asyncio.timeout(timeout_s):
                await wait_until(lambda: self.hover.hovering or self._in_control() is not None)
        except TimeoutError:
            pass
        lost = self._in_control()
        if lost is not None:
            return lost
        if not self.hover.hovering:
            return refuse(
                ReplyCode.NOT_HOVERING,
                f"no steady hover within {timeout_s:g} s (|z − z_ref| ≤ "
                f"{self.config.hover.tolerance_m:g} m, |vz| ≤ {self.config.hover.max_speed_m_s:g} "
                f"m/s for {self.config.hover.steady_s:g} s)",
            )
        return None

    async def _switch_dob(self, dob: DobSetting) -> dict[str, Any] | None:
        """Switch the running DOB to the one the drop hovers with, then wait for the switch to
        complete and for a steady hover again; the refusal if it did not settle."""
        h = self.config.hover
        hover_dob = DobSetting.STANDARD if dob == "hybrid" else dob
        running = DobSetting.STANDARD if self.law.dob_mode == "hybrid" else self.law.dob_mode
        if hover_dob == running:
            return None
        self.law.set_dob(hover_dob)
        self.recorder.event(
            time.monotonic(), "dob_switch", dob_from=running, dob_to=hover_dob, reason="drop"
        )
        log.info("drop: DOB %s → %s in the hover", running, hover_dob)
        limit_s = h.dob_switch_ramp_s + h.steady_s + h.drop_wait_s
        try:
            async with asyncio.timeout(limit_s):
                await wait_until(lambda: self.law.dob_switch_done or self._in_control() is not None)
        except TimeoutError:
            pass
        # a hover that was steady across the switch must stay steady for steady_s after it
        await asyncio.sleep(h.steady_s)
        refusal = await self._wait_hover(h.drop_wait_s)
        if refusal is not None:
            refusal["error"] = f"after switching the DOB to {hover_dob}: {refusal['error']}"
        return refusal

    def validate_again(self) -> dict[str, Any] | None:
        """State checks repeated after the (possibly slow) learning-signal computation."""
        lost = self._in_control()
        if lost is not None:
            return lost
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

    async def _supervise(
        self, sup: ReleaseSupervisor, ack_task: asyncio.Task[dict[str, Any]]
    ) -> dict[str, Any]:
        """Wait for the release's ack and its physics check while the control loop flies;
        d̂_l is stopped the moment the ack is a refusal, the ack deadline
        (``payload.release.ack_timeout_s``) passes, or the check finds nothing fell.
        Returns the ack's fields (``{"error": ...}`` without one)."""
        cfg = self.config
        loop = asyncio.get_running_loop()
        ack_deadline = loop.time() + cfg.payload.release.ack_timeout_s
        ack: dict[str, Any] = {}

        def on_ack(task: asyncio.Task[dict[str, Any]]) -> None:
            # Runs in the event loop as soon as MAVSDK hands over the ack: a refusal stops
            # d̂_l before the next control sample.
            nonlocal ack
            if task.cancelled():
                ack = {"error": "cancelled"}
            elif task.exception() is not None:
                ack = {"error": str(task.exception())}
            else:
                ack = task.result()
            if sup.ack_result is None:
                result = ack.get("result")
                sup.on_ack(result if isinstance(result, int) else None, t_s=time.monotonic())

        ack_task.add_done_callback(on_ack)
        give_up = ack_deadline + cfg.payload.release_check.delay_s + 2.0
        while loop.time() < give_up:
            if sup.ack_result is None and loop.time() >= ack_deadline:
                # no ack in time: as refused (MAVSDK may still be waiting)
                sup.on_ack(None, t_s=time.monotonic())
                ack = {"error": f"no ack within {cfg.payload.release.ack_timeout_s:g} s"}
            sup.poll()
            lost = self.failsafe.reason is not None or not self.sequencer.controlling
            if sup.ack_result is not None and (sup.check is not None or lost):
                break
            await asyncio.sleep(_SUPERVISE_PERIOD_S)
        if sup.ack_result is None:
            sup.on_ack(None, t_s=time.monotonic())
        self.recorder.event(time.monotonic(), "release_ack", result=ack.get("result"), ack=ack)
        return ack

    async def _persist_verdict(
        self, sup: ReleaseSupervisor, previous: PayloadRecord, mass_kg: float
    ) -> None:
        """Record the payload state the verdict implies (``release_pending`` is already on
        disk): ``released``, or the ``attached`` record from before the drop."""
        payload = self.payload
        after = sup.payload_after
        try:
            if after is PayloadAfter.RELEASED:
                payload.record = await asyncio.to_thread(
                    payload.store.record_released, mass_kg=mass_kg, source="vehicle"
                )
            elif after is PayloadAfter.ATTACHED:
                payload.record = await asyncio.to_thread(payload.store.save, previous)
                payload.released = False
        except (StateStoreError, ValueError) as exc:  # pending is on disk: still no re-send
            log.error("cannot persist %s (%s); the state file says release_pending", after, exc)

    async def run(self, mass_kg: Any, dob: DobSetting | None, method: str | None) -> dict[str, Any]:
        """Validate and, if accepted, execute one drop; returns the reply dict. ``dob`` /
        ``method`` ``None``: the config's ``control.dob`` / ``control.method``."""
        meth = method or self.config.control.method
        dob = dob or self.config.control.dob
        refusal = self.validate(mass_kg, dob, meth)
        if refusal is not None:
            return refusal
        m = float(mass_kg)
        t0 = time.monotonic()
        dob_before = self.law.dob_mode
        # waiting for the hover does not hold the command slot: a land (or any command) in
        # the meantime is served, and this drop then finds control gone or the slot taken
        refusal = await self._wait_hover(self.config.hover.drop_wait_s)
        if refusal is not None:
            return refusal
        if self.slot.busy:
            return refuse(ReplyCode.BUSY, f"{self.slot.busy} in progress")
        # Not cancellable: a land/abort preempting the drop is seen in the window wait below
        # (the payload-state writes and the release ack always finish), and before the release.
        async with self.slot.hold("drop", cancellable=False):
            t_hover = time.monotonic()
            refusal = await self._switch_dob(dob)
            if refusal is not None:
                return refusal
            if self.slot.preempted.is_set():
                return aborted(f"preempted by {self.slot.preempted_by} before the release")
            t_switch = time.monotonic()
            d_l: NDArray[np.float64] | None = None
            if dob == "hybrid":
                if self._refining is not None:  # the previous drop's refinement first
                    with contextlib.suppress(Exception):
                        await self._refining
                d_l, refusal = await self._learning_signal(m, meth)
                if refusal is not None:
                    return refusal
                refusal = self.validate_again()
                if refusal is not None:
                    return refusal
            report = await self._release_and_record(m, dob, meth, d_l)
            if report.get("accepted"):
                report.update(
                    dob_before=dob_before,
                    hover_wait_s=round(t_hover - t0, 3),
                    dob_switch_s=round(t_switch - t_hover, 3),
                )
            return report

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
        sup = ReleaseSupervisor(law=law, config=cfg, mass_kg=mass_kg, t0_s=t_release_s)
        ack = await self._supervise(sup, ack_task)
        result = ack.get("result")
        verdict = sup.to_json()
        self.recorder.event(time.monotonic(), "release_check", **verdict)
        await self._persist_verdict(sup, previous, mass_kg)
        check = sup.check
        report: dict[str, Any] = {
            "accepted": True,
            "mass_kg": mass_kg,
            "dob": dob,
            "method": method,
            "log": str(self.log_path) if self.log_path else None,
            "release_result": result,
            "release_check": None if check is None else check.outcome.value,
            "release": verdict,
        }
        outcome = None if check is None else check.outcome
        log.log(
            logging.INFO if outcome is ReleaseOutcome.CONFIRMED and sup.accepted else logging.ERROR,
            "release verdict: %s",
            json.dumps(verdict),
        )
        if sup.refused or (outcome is ReleaseOutcome.UNCONFIRMED and sup.physics_acts):
            # Refused, or nothing fell: no drop window to report (d̂_l was stopped); the
            # payload state says what is known.
            refused = sup.refused
            report.update(
                completed=False,
                code=ReplyCode.RELEASE_REFUSED if refused else ReplyCode.RELEASE_UNCONFIRMED,
                error=(
                    f"the autopilot refused the release (ack {sup.ack_result})"
                    if refused
                    else "acknowledged, but the vehicle did not get lighter"
                )
                + f"; payload state {sup.payload_after.value}",
            )
            self.recorder.report(report)
            return report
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
        if not law.drop_window_done or check is None:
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
            ok = check.outcome is ReleaseOutcome.CONFIRMED or not sup.physics_acts
            try:
                met = compute_drop_metrics(
                    w.t_s, w.z_m, w.z_ref_m, t_release_s, cfg.payload.window_s, 1.0 / law.dt_s
                )
                report.update(
                    completed=True,
                    code=ReplyCode.OK if ok else ReplyCode.MASS_MISMATCH,
                    error=None
                    if ok
                    else f"the vehicle lost about {check.estimated_mass_kg:.3f} kg, "
                    f"not {mass_kg:g} kg",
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
            else:
                if dob == "hybrid" and report["code"] == ReplyCode.OK:
                    self._refine(mass_kg, method, w, t_release_s, met.l2_m)
        self.recorder.report(report)
        return report

    def _refine(self, mass_kg: float, method: str, w: Any, t_release_s: float, l2_m: float) -> None:
        """Hand the window to the learning source's refinement in a worker thread."""
        source = self.learning
        if source is None or not self.config.predictor.refine_after_drop:
            return
        job = functools.partial(
            source.after_drop,
            mass_kg,
            method,
            t_s=w.t_s,
            z_m=w.z_m,
            z_ref_m=w.z_ref_m,
            t_release_s=t_release_s,
            l2_m=l2_m,
        )
        fut = asyncio.get_running_loop().run_in_executor(None, job)

        def done(f: asyncio.Future[dict[str, Any] | None]) -> None:
            if f.cancelled():
                return
            exc = f.exception()
            entry: dict[str, Any] = (
                {"mass_kg": mass_kg, "error": str(exc)}
                if exc is not None
                else {"mass_kg": mass_kg, **(f.result() or {"skipped": True})}
            )
            if exc is not None:
                log.error("refinement after the %g kg drop failed: %s", mass_kg, exc)
            self.refinement_log.append(entry)
            del self.refinement_log[:-32]
            self.recorder.event(time.monotonic(), "refinement", **entry)

        fut.add_done_callback(done)
        self._refining = fut
