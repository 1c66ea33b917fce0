"""The companion daemon: its parts, entered in order and left in reverse.

Entered in this order (and left in reverse, so control is handed back to the autopilot while
the MAVLink link is still open, and the log is finished last):

1. the zenoh session (connects to the mocap source, listens for the mission client);
0. the lock on the state directory (a second daemon on it refuses to start);
2. the flight log (:class:`~companion.flightlog.FlightLogWriter`, its own writer thread) on a
   new, uniquely named file, old logs pruned (:mod:`companion.flightlog.files`);
3. the vehicle link (:class:`~companion.daemon.vehicle_link.VehicleLink`, telemetry loops);
   the payload state is reconciled with it (:mod:`companion.daemon.payload`);
4. the control law and the flight sequencer (:mod:`companion.flight.sequencer`) over the
   MAVSDK adapter; the learning-signal design is warmed up;
5. the mocap input (:class:`~companion.daemon.mocap_input.MocapInput`);
6. the systemd watchdog (:class:`~companion.daemon.watchdog.Watchdog`, fed by the control loop);
7. the control supervisor: a TaskGroup of the control loop (:mod:`companion.daemon.control_loop`,
   once per mocap batch), the telemetry log (20 Hz) and the failsafe state machine
   (:mod:`companion.daemon.failsafe`); leaving it hands control back (hold, if the autopilot
   is still in the daemon's offboard mode);
8. the mission API (:class:`~companion.daemon.mission_api.MissionApiServer`) with the command
   handlers (:mod:`companion.daemon.commands`, :mod:`companion.daemon.drop`), its
   authenticator (:func:`~companion.daemon.auth.authenticator_from_config`, built first of
   all so that a missing token stops the start at once) and the debug-stall hook, if
   ``debug.allow_stall``.

If the control supervisor or the mission API's task ends while the daemon runs, that part
has failed: :meth:`CompanionService.run_until` raises :class:`ServiceFailedError`, and leaving
the service hands control back, so ``companion run`` exits non-zero (systemd restarts it).

systemd: ``READY=1`` once the control loop runs (:meth:`CompanionService.wait_running`, sent by
:mod:`companion.cli.run`), ``STOPPING=1`` on SIGTERM.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from contextlib import AsyncExitStack
from pathlib import Path
from typing import Any

from companion.config import CompanionConfig
from companion.control.design import design_for_mode, load_design_file
from companion.control.law import ControlLaw
from companion.daemon import preflight
from companion.daemon.auth import authenticator_from_config
from companion.daemon.busy import CommandSlot
from companion.daemon.commands import MissionCommands
from companion.daemon.control_loop import ControlLoop
from companion.daemon.drop import DropSequence, LearningSignalSource
from companion.daemon.failsafe import Failsafe
from companion.daemon.flight_vehicle import MavsdkFlightVehicle
from companion.daemon.hover import HoverDetector
from companion.daemon.identification import IdentificationFlight
from companion.daemon.mission_api import MissionApiServer
from companion.daemon.mocap_input import MocapInput
from companion.daemon.offboard import OffboardEntry
from companion.daemon.payload import PayloadTracker
from companion.daemon.recording import run_telemetry
from companion.daemon.state_store import StateStore, lock_state_directory
from companion.daemon.vehicle_link import VehicleLink
from companion.daemon.watchdog import SystemdNotifier, Watchdog
from companion.errors import CompanionError
from companion.flight.sequencer import FlightSequencer
from companion.flightlog.files import enforce_retention, open_flight_log
from companion.flightlog.recorder import FlightRecorder
from companion.tasks import AsyncResource, cancel_and_wait
from companion.wire.session import open_session

__all__ = ["CompanionService", "ServiceFailedError"]

log = logging.getLogger(__name__)

_SEVERITY_LEVEL = {
    preflight.Severity.ERROR: logging.ERROR,
    preflight.Severity.WARNING: logging.WARNING,
    preflight.Severity.INFO: logging.INFO,
}


class ServiceFailedError(CompanionError):
    """A part of the running daemon (control supervisor, mission API) ended."""


class CompanionService(AsyncResource):
    """The daemon. ``learning``: the hybrid DOB's learning-signal source (``None``: hybrid
    drops are refused ``unsupported``)."""

    def __init__(
        self, config: CompanionConfig, *, learning: LearningSignalSource | None = None
    ) -> None:
        self.config = config
        self.learning = learning
        self.notifier = SystemdNotifier.from_env()
        self.log_path: Path | None = None
        self.control: ControlLoop | None = None
        self._stack = AsyncExitStack()
        self._supervisor: asyncio.Task[None] | None = None
        self._failure: asyncio.Future[str] | None = None

    async def __aenter__(self) -> CompanionService:
        try:
            await self._enter(self.config)
        except BaseException:
            await self._stack.aclose()
            raise
        return self

    async def aclose(self) -> None:
        await self._stack.aclose()

    async def _enter(self, cfg: CompanionConfig) -> None:
        st = self._stack
        # One daemon per state directory, before anything is opened or written.
        st.enter_context(lock_state_directory(cfg.state_directory))
        self._failure = asyncio.get_running_loop().create_future()
        authenticator = authenticator_from_config(
            cfg.auth, vehicle=cfg.vehicle.name, state_dir=cfg.state_directory
        )
        if cfg.control.design_file is not None:
            # Refuse a design made for another mode or sample time before anything connects.
            load_design_file(
                cfg.control.design_file, cfg.control.mode, dt_s=cfg.control.sample_time_s
            )
        session = open_session(
            listen=cfg.zenoh.listen, connect=cfg.zenoh.connect, extra_json5=cfg.zenoh.extra
        )
        st.callback(session.close)
        writer = open_flight_log(  # started: a file of that name is now this run's
            cfg.log_directory,
            cfg.vehicle.name,
            config_snapshot=cfg.snapshot(),
            rotate_bytes=int(cfg.log.rotate_mb * 1e6),
        )
        st.callback(writer.close)
        self.log_path = writer.path
        enforce_retention(
            cfg.log_directory,
            max_total_bytes=int(cfg.log.max_total_mb * 1e6),
            max_age_s=cfg.log.max_age_days * 86400.0,
            keep=writer.paths,
        )
        recorder = FlightRecorder(writer)
        link = await st.enter_async_context(VehicleLink(config=cfg))
        findings = link.check_connect()
        for f in findings:
            log.log(_SEVERITY_LEVEL[f.severity], "preflight: %s", f.message)
        recorder.event(
            time.monotonic(), "preflight", stage="connect", findings=[f.to_json() for f in findings]
        )
        payload = PayloadTracker(
            config=cfg, store=StateStore(state_dir=cfg.state_directory, vehicle=cfg.vehicle.name)
        )
        vs = link.state
        payload.reconcile(on_ground=not vs.armed and vs.landed_state in ("ON_GROUND", "UNKNOWN"))

        design = design_for_mode(
            cfg.control.mode,
            hover_thrust=link.hover_thrust,
            design_file=cfg.control.design_file,
            dt_s=cfg.control.sample_time_s,
            motor_lag_s=cfg.control.motor_lag_s,
            q_cutoff_hz=cfg.control.thrust_q_cutoff_hz,
        )
        law = ControlLaw(cfg.law_config(), design, hover_thrust=link.hover_thrust)
        bind = getattr(self.learning, "bind", None)
        if bind is not None:
            bind(design, link.hover_thrust)
        vehicle = MavsdkFlightVehicle(link)
        sequencer = FlightSequencer(law=law, vehicle=vehicle, recorder=recorder)
        await self._warm_up()
        recorder.event(
            time.monotonic(),
            "start",
            autopilot=link.autopilot,
            hover_thrust=link.hover_thrust,
            hover_thrust_source=link.hover_thrust_source,
            design=design.to_json(),
        )

        mocap = await st.enter_async_context(
            MocapInput(
                session=session,
                key=cfg.mocap_key,
                config=cfg.mocap,
                sample_time_s=cfg.control.sample_time_s,
                recorder=recorder,
            )
        )
        watchdog = await st.enter_async_context(Watchdog(notifier=self.notifier))
        hover = HoverDetector(cfg.hover, in_control=lambda: sequencer.controlling)
        offboard = OffboardEntry(
            config=cfg,
            sequencer=sequencer,
            vehicle=vehicle,
            link=link,
            mocap=mocap,
            recorder=recorder,
        )
        failsafe = Failsafe(
            config=cfg,
            link=link,
            sequencer=sequencer,
            mocap=mocap,
            recorder=recorder,
        )
        control = ControlLoop(
            config=cfg,
            mocap=mocap,
            sequencer=sequencer,
            link=link,
            failsafe=failsafe,
            hover=hover,
            watchdog=watchdog,
            recorder=recorder,
        )
        self.control = control

        async def supervise() -> None:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(control.run(), name="control_loop")
                tg.create_task(run_telemetry(link, recorder), name="telemetry_loop")
                tg.create_task(failsafe.run(), name="failsafe")

        async def stop_control() -> None:
            await cancel_and_wait(self._supervisor)
            await offboard.hand_back("shutdown")

        self._supervisor = asyncio.create_task(supervise(), name="control_supervisor")
        st.push_async_callback(stop_control)
        self._watch(self._supervisor, "control supervisor")

        slot = CommandSlot()
        drops = DropSequence(
            config=cfg,
            link=link,
            vehicle=vehicle,
            sequencer=sequencer,
            control=control,
            failsafe=failsafe,
            hover=hover,
            payload=payload,
            slot=slot,
            recorder=recorder,
            learning=self.learning,
            log_path=self.log_path,
            # the accepted-frame rate of the mocap input, when it measures one
            rate_hz=getattr(mocap, "rate_hz", None),
        )
        commands = MissionCommands(
            config=cfg,
            link=link,
            mocap=mocap,
            sequencer=sequencer,
            offboard=offboard,
            control=control,
            failsafe=failsafe,
            hover=hover,
            payload=payload,
            slot=slot,
            drops=drops,
            identification=IdentificationFlight(
                config=cfg,
                link=link,
                sequencer=sequencer,
                failsafe=failsafe,
                hover=hover,
                slot=slot,
                recorder=recorder,
                log_path=self.log_path,
            ),
            watchdog=watchdog,
            recorder=recorder,
            log_path=self.log_path,
            preflight_findings=findings,
        )
        # A hook that stops the control loop is served only when enabled *and* signed.
        stall_served = cfg.debug.allow_stall and authenticator is not None
        if cfg.debug.allow_stall and not stall_served:
            log.error("debug.allow_stall needs a token (auth.token_file): debug_stall not served")
        api = await st.enter_async_context(
            MissionApiServer(
                session=session,
                vehicle=cfg.vehicle.name,
                handler=commands,
                authenticator=authenticator,
                max_in_flight=cfg.api.max_in_flight,
                rate_per_key_hz=cfg.api.rate_per_key_hz,
                burst_per_key=cfg.api.burst_per_key,
                debug_stall=control.request_stall if stall_served else None,
                unauthenticated_warning_period_s=cfg.auth.unauthenticated_warning_period_s,
            )
        )
        self._watch(api.serving, "mission API")
        if stall_served:
            log.warning("debug.allow_stall: serving debug_stall (test hook, not for flight)")
        log.info("companion daemon up: vehicle %s, mode %s", cfg.vehicle.name, cfg.control.mode)

    async def _warm_up(self) -> None:
        """Before the control loop starts (on the ground): build the learning-signal design
        of the configured method (its imports and design hash would otherwise run in the
        first ``drop``, holding the GIL in bursts while the loop flies), then collect and
        freeze the start-up objects (``gc.freeze``), so the cyclic collector's full passes
        no longer walk them (a full pass over the daemon's ~10⁵ start-up objects takes about
        two control samples; after the freeze, microseconds)."""
        warm_up = getattr(self.learning, "warm_up", None)
        if warm_up is not None:
            t0 = time.monotonic()
            try:
                await asyncio.to_thread(warm_up)
            except Exception as exc:  # the drop path will compute (or refuse) on demand
                log.warning("learning-signal warm-up failed: %s", exc)
            else:
                log.info("learning-signal design ready in %.2f s", time.monotonic() - t0)
        gc.collect()
        gc.freeze()

    def _watch(self, task: asyncio.Task[None], part: str) -> None:
        """A part's task ending before the service closes it is a failure of the daemon."""

        def done(t: asyncio.Task[None]) -> None:
            failure = self._failure
            if failure is None or failure.done() or t.cancelled():
                return
            exc = t.exception()
            why = f"{part} ended: {exc!r}" if exc is not None else f"{part} ended"
            log.critical("%s; handing control back and exiting", why, exc_info=exc)
            failure.set_result(why)

        task.add_done_callback(done)

    async def run_until(self, stop: asyncio.Event) -> None:
        """Wait until ``stop`` is set.

        :raises ServiceFailedError: a part of the daemon ended first (see module docstring).
        """
        assert self._failure is not None, "not entered"
        stopped = asyncio.ensure_future(stop.wait())
        waiters: set[asyncio.Future[Any]] = {stopped, self._failure}
        try:
            await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopped.cancel()
        if self._failure.done() and not stop.is_set():
            raise ServiceFailedError(self._failure.result())

    async def wait_running(self, timeout_s: float = 5.0) -> bool:
        """Wait until the control loop has run one iteration (then send ``READY=1``)."""
        if self.control is None:
            return False
        try:
            async with asyncio.timeout(timeout_s):
                await self.control.running.wait()
        except TimeoutError:
            return False
        return True
