"""The companion daemon: async context managers composed by an ``AsyncExitStack``.

Entered in this order (and left in reverse, so control is handed back to the autopilot while
the MAVLink link is still open, and the log is finished last):

1. the zenoh session (connects to the mocap source, listens for the mission client);
2. the flight log (:class:`~companion.flightlog.FlightLogWriter`, its own writer thread);
3. the vehicle link (:class:`~companion.daemon.vehicle_link.VehicleLink`, telemetry loops);
4. the mocap input (:class:`~companion.daemon.mocap_input.MocapInput`);
5. the systemd watchdog (:class:`~companion.daemon.watchdog.Watchdog`, fed by the control loop);
6. the control supervisor: a TaskGroup of ``control_loop`` (once per pose, event-driven at the
   mocap rate), ``telemetry_loop`` (``/telemetry`` at 20 Hz), ``failsafe_loop`` and
   ``link_loop``; its exit hands control back (offboard stop → hold);
7. the mission API (:class:`~companion.daemon.mission_api.MissionApiServer`), with this
   service as the handler (takeoff / drop / land / status).

systemd: ``READY=1`` once the control loop runs (:meth:`CompanionService.wait_running`, sent by
``run_cli``), ``STOPPING=1`` on SIGTERM; the watchdog is fed once per control-loop iteration
(a pose or a stale-mocap timeout), so a stalled loop stops the ``WATCHDOG=1`` pings.

Payload state (:mod:`companion.daemon.state_store`, ``$STATE_DIRECTORY``): loaded on start and
reconciled with the vehicle, see :meth:`CompanionService._reconcile_payload`.

Failsafes: more than ``failsafe.stale_mocap_timeout_s`` without a pose → no setpoint is computed
from stale data, offboard stop → hold (or land), logged and reported in ``status``. Lost link →
commanding stops; after the reconnect offboard is resumed only if
``failsafe.resume_offboard_after_reconnect``. The autopilot leaving offboard on its own (its
offboard-loss failsafe, a pilot) → ``offboard_lost``: commanding stops, offboard stop → hold.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import sys
import time
from collections.abc import Callable
from contextlib import AsyncExitStack
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from companion.config import CompanionConfig
from companion.control.design import design_for_mode
from companion.control.law import ControlLaw, ControlOutput
from companion.daemon.drop import LearningSignalSource, run_drop
from companion.daemon.mission_api import MissionApiServer
from companion.daemon.mocap_input import MocapInput, ReceivedPose
from companion.daemon.state_store import PayloadState, StateStore, StateStoreError
from companion.daemon.state_store import VehicleState as PayloadRecord
from companion.daemon.vehicle_link import VehicleLink, pose_to_ned
from companion.daemon.watchdog import SystemdNotifier, Watchdog
from companion.flightlog import FlightLogWriter
from companion.tasks import cancel_and_wait
from companion.zenoh_session import open_session
from mission.schema import DropRequest, GotoRequest, LandRequest, StatusRequest, TakeoffRequest

__all__ = ["CompanionService"]

log = logging.getLogger(__name__)

_HANDBACK_TIMEOUT_S = 1.0


async def _wait_until(predicate: Callable[[], bool], poll_s: float = 0.02) -> None:
    """Poll a telemetry/state predicate (the snapshot is updated by other loops; the caller
    bounds the wait with ``asyncio.timeout``)."""
    while not predicate():  # noqa: ASYNC110 -- telemetry snapshot, no event to wait on
        await asyncio.sleep(poll_s)


def _refuse(code: str, error: str) -> dict[str, Any]:
    return {"accepted": False, "completed": False, "code": code, "error": error}


class CompanionService:
    """The daemon. ``learning``: the hybrid DOB's learning-signal source (``None``: hybrid
    drops are refused ``unsupported``)."""

    def __init__(
        self, config: CompanionConfig, *, learning: LearningSignalSource | None = None
    ) -> None:
        self.config = config
        self.learning = learning
        self.busy: str | None = None
        self.failsafe: str | None = None
        self.controlling = False
        self.payload_released = False
        self.hovering = False
        self.window_done = asyncio.Event()
        #: Run once by the control loop with the next pose's time (s), before that sample's
        #: control step: the drop's release (Algorithm 1, see ``companion.daemon.drop``).
        self.release_hook: Callable[[float], None] | None = None
        self.log_path: Path | None = None
        self._stack = AsyncExitStack()
        self._failsafe_wakeup = asyncio.Event()
        self._steady_since: float | None = None
        self._vz_f = 0.0
        self._z_prev: tuple[float, float] | None = None
        self._z_ground = 0.0
        self._active_limits: set[str] = set()
        self._supervisor: asyncio.Task[None] | None = None
        self._offboard_confirmed = False
        self.samples = 0
        self.loop_iterations = 0
        #: Frames stepped without a setpoint of their own (a backlog of mocap frames).
        self.caught_up_samples = 0
        self.notifier = SystemdNotifier.from_env()
        self.payload_state = PayloadRecord(
            payload=PayloadState.UNKNOWN, vehicle=config.vehicle.name, reason="not loaded"
        )
        self._running = asyncio.Event()
        self._stall_s = 0.0
        self._debug_queryable: Any = None

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> CompanionService:
        cfg = self.config
        try:
            await self._enter(cfg)
        except BaseException:
            await self._stack.aclose()
            raise
        return self

    async def _enter(self, cfg: CompanionConfig) -> None:
        st = self._stack
        self.session = open_session(
            listen=cfg.zenoh.listen, connect=cfg.zenoh.connect, extra_json5=cfg.zenoh.extra
        )
        st.callback(self.session.close)
        directory = cfg.log_directory
        directory.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
        self.log_path = directory / f"flight-{cfg.vehicle.name}-{stamp}.mcap"
        self.flightlog = st.enter_context(
            FlightLogWriter(
                self.log_path,
                config_snapshot=cfg.snapshot(),
                rotate_bytes=int(cfg.log.rotate_mb * 1e6),
                overwrite=True,
            )
        )
        self.vehicle = await st.enter_async_context(VehicleLink(config=cfg))
        self.store = StateStore(state_dir=cfg.state_directory, vehicle=cfg.vehicle.name)
        self._reconcile_payload()
        design = design_for_mode(
            cfg.control.mode,
            hover_thrust=self.vehicle.hover_thrust,
            design_file=cfg.control.design_file,
            dt_s=cfg.control.sample_time_s,
            motor_lag_s=cfg.control.motor_lag_s,
            q_cutoff_hz=cfg.control.thrust_q_cutoff_hz,
        )
        self.law = ControlLaw(cfg.law_config(), design, hover_thrust=self.vehicle.hover_thrust)
        bind = getattr(self.learning, "bind", None)
        if bind is not None:
            bind(design, self.vehicle.hover_thrust)
        await self._warm_up()
        self.log_event(
            time.monotonic(),
            "start",
            autopilot=self.vehicle.autopilot,
            hover_thrust=self.vehicle.hover_thrust,
            hover_thrust_source=self.vehicle.hover_thrust_source,
            design=design.to_json(),
        )
        self.mocap = await st.enter_async_context(
            MocapInput(session=self.session, key=cfg.mocap_key)
        )
        self.watchdog = await st.enter_async_context(Watchdog(notifier=self.notifier))
        self._supervisor = asyncio.create_task(self._supervise(), name="control_supervisor")
        st.push_async_callback(self._stop_control)
        authenticator = None
        if cfg.auth.token_file is not None:
            from companion.daemon.auth import RequestAuthenticator, load_secret

            authenticator = RequestAuthenticator(
                load_secret(cfg.auth.token_file), vehicle=cfg.vehicle.name
            )
        self.mission = await st.enter_async_context(
            MissionApiServer(
                session=self.session,
                vehicle=cfg.vehicle.name,
                handler=self,
                authenticator=authenticator,
            )
        )
        if cfg.debug.allow_stall:
            self._declare_debug_stall()
            st.callback(self._undeclare_debug_stall)
        log.info("companion daemon up: vehicle %s, mode %s", cfg.vehicle.name, cfg.control.mode)

    async def _warm_up(self) -> None:
        """Before the control loop starts (on the ground): build the learning-signal design
        of the configured method (its imports and design hash would otherwise run in the
        first ``drop``, holding the GIL in bursts while the loop flies), then collect and
        freeze the start-up objects (``gc.freeze``), so the cyclic collector's full passes
        no longer walk them (a full pass over the daemon's ~10⁵ start-up objects took 20 ms
        on this project's x86 CI core, two control samples; after the freeze, microseconds)."""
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

    async def wait_running(self, timeout_s: float = 5.0) -> bool:
        """Wait until the control loop has run one iteration (then send ``READY=1``)."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._running.wait()
        except TimeoutError:
            return False
        return True

    # ------------------------------------------------------------------ payload state
    def _reconcile_payload(self) -> None:
        """The payload state on start, from the state file and the vehicle (conservative).

        * ``released`` / ``release_pending`` on disk → released: never released again
          (pending means a crash between persisting and the ack: it may have gone).
        * ``attached`` on disk → attached, drops allowed.
        * ``unknown`` (no file, corrupt, other vehicle) → drops refused ``payload_unknown``,
          unless ``payload.assume_attached_on_start`` and the vehicle is disarmed on the
          ground (the operator loaded it before starting): then recorded ``attached``.
          MAVLink has no standard gripper-state report, so the vehicle cannot confirm more.
        """
        stored = self.store.load()
        st = self.vehicle.state
        on_ground = not st.armed and st.landed_state in ("ON_GROUND", "UNKNOWN")
        if stored.payload is PayloadState.UNKNOWN and self.config.payload.assume_attached_on_start:
            if on_ground:
                try:
                    stored = self.store.record_attached(mass_kg=None, source="config")
                except StateStoreError as exc:
                    log.error("cannot persist the attached payload: %s", exc)
            else:
                log.warning("payload state unknown and the vehicle is in the air: drops refused")
        self.payload_state = stored
        self.payload_released = stored.payload in (
            PayloadState.RELEASED,
            PayloadState.RELEASE_PENDING,
        )
        log.info(
            "payload state on start: %s (%s)",
            stored.payload.value,
            stored.reason or stored.source,
        )

    # ------------------------------------------------------------------ debug stall
    def _declare_debug_stall(self) -> None:
        """``companion/<vehicle>/debug_stall`` ``{"duration_s": S}`` (``debug.allow_stall``):
        the control loop stops (no setpoints, no watchdog feed) for S ≤ 30 s."""
        import json

        loop = asyncio.get_running_loop()
        key = f"companion/{self.config.vehicle.name}/debug_stall"

        def on_query(query: Any) -> None:
            try:
                body = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
                duration_s = float(body.get("duration_s", 1.0))
                if not 0.0 < duration_s <= 30.0:
                    raise ValueError("duration_s must be in (0, 30]")
            except (ValueError, TypeError, AttributeError) as exc:
                query.reply(key, json.dumps({"accepted": False, "error": str(exc)}))
                return
            loop.call_soon_threadsafe(self._request_stall, duration_s)
            query.reply(key, json.dumps({"accepted": True, "duration_s": duration_s}))

        self._debug_queryable = self.session.declare_queryable(key, on_query)
        log.warning("debug.allow_stall: serving %s (test hook, not for flight)", key)

    def _undeclare_debug_stall(self) -> None:
        if self._debug_queryable is not None:
            with contextlib.suppress(Exception):
                self._debug_queryable.undeclare()
            self._debug_queryable = None

    def _request_stall(self, duration_s: float) -> None:
        self._stall_s = duration_s
        self.mocap.wake()

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self._stack.aclose()

    async def _stop_control(self) -> None:
        await cancel_and_wait(self._supervisor)
        if self.controlling or self.vehicle.state.flight_mode == "OFFBOARD":
            self.controlling = False
            self.log_event(time.monotonic(), "mode", action="handback", reason="shutdown")
            try:
                async with asyncio.timeout(_HANDBACK_TIMEOUT_S):
                    await self.vehicle.stop_offboard_hold()
            except Exception as exc:
                log.warning("handing control back on shutdown failed: %s", exc)

    async def _supervise(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._control_loop(), name="control_loop")
            tg.create_task(self._telemetry_loop(), name="telemetry_loop")
            tg.create_task(self._failsafe_loop(), name="failsafe_loop")
            tg.create_task(self._link_loop(), name="link_loop")

    # ------------------------------------------------------------------ logging helpers
    def log_event(self, t_s: float, kind: str, **fields: Any) -> None:
        self.flightlog.write("/event", t_s, {"t_s": t_s, "kind": kind, **fields})

    def log_report(self, report: dict[str, Any]) -> None:
        self.flightlog.write("/drop_report", time.monotonic(), dict(report))

    # ------------------------------------------------------------------ loops
    async def _control_loop(self) -> None:
        cfg = self.config
        timeout_s = cfg.failsafe.stale_mocap_timeout_s
        vehicle = self.vehicle
        while True:
            batch = await self.mocap.wait_poses(timeout_s)
            self.watchdog.feed()  # every iteration: liveness of the loop, not of the mocap
            self.loop_iterations += 1
            self._running.set()
            if self._stall_s > 0.0:  # debug.allow_stall test hook: a stuck control loop
                stall_s, self._stall_s = self._stall_s, 0.0
                log.warning("debug stall: control loop stopped for %.2f s", stall_s)
                self.log_event(time.monotonic(), "debug_stall", duration_s=stall_s)
                await asyncio.sleep(stall_s)
                continue
            if not batch:
                # Decide on the pose's age, not on the wait: after the loop was blocked (GIL,
                # load) the timeout can fire before a pose that has just arrived is delivered.
                if self.controlling and self.failsafe is None and self.mocap.age_s() > timeout_s:
                    self._trigger_failsafe("stale_mocap")
                continue
            if (
                self.controlling
                and self._offboard_confirmed
                and vehicle.state.flight_mode not in ("OFFBOARD", "UNKNOWN")
                and self.failsafe is None
            ):
                self._trigger_failsafe("offboard_lost")
            newest = batch[-1]
            self.caught_up_samples += len(batch) - 1
            for rp in batch:  # every frame steps C and the DOB; the newest one is commanded
                self._sample(rp, commanded=rp is newest)
            vehicle.send_vision(newest.pose)

    def _sample(self, rp: ReceivedPose, *, commanded: bool) -> None:
        """One mocap frame through the control law (one Ts of C and the DOB), logged; the
        setpoint is sent (and a pending release fired) only for the ``commanded`` frame, the
        newest: older frames of a backlog only advance the discrete-time state."""
        p, t = rp.pose, rp.t_rx_s
        law, flog = self.law, self.flightlog
        if self.controlling and self.failsafe is None and self.vehicle.link_up:
            if commanded and self.release_hook is not None:
                hook, self.release_hook = self.release_hook, None
                hook(t)
            out = law.step(p.z_m, (p.x_m, p.y_m), t, seq=p.seq)
            if commanded:
                self._send(out)
                flog.write("/setpoint", t, out.setpoint.to_log())
            flog.write("/dob", t, out.dob.to_log())
            self._log_limits(t, out)
            if law.drop_window_done:
                self.window_done.set()
        self.samples += 1
        flog.write("/pose", t, {"t_s": t, **p.to_log()})
        self._update_hovering(p.z_m, p.t_us * 1e-6)

    def _send(self, out: ControlOutput) -> None:
        sp = out.setpoint
        if sp.mode == "thrust":
            self.vehicle.send_attitude(
                roll_deg=sp.roll_deg,
                pitch_deg=sp.pitch_deg,
                yaw_deg=sp.yaw_deg,
                thrust=sp.thrust_norm,
            )
        else:
            self.vehicle.send_position_ned(
                north_m=sp.x_ned_m, east_m=sp.y_ned_m, down_m=sp.z_ned_m, yaw_deg=sp.yaw_deg
            )

    def _log_limits(self, t: float, out: ControlOutput) -> None:
        now = set(out.limits)
        for name in now - self._active_limits:
            self.log_event(t, "limit", limit=name, state="on")
            log.info("limit %s active", name)
        for name in self._active_limits - now:
            self.log_event(t, "limit", limit=name, state="off")
        self._active_limits = now

    def _update_hovering(self, z_m: float, t: float) -> None:
        """``t``: the pose's capture time (s), so arrival jitter does not corrupt the speed."""
        if self._z_prev is not None and t > self._z_prev[1]:
            raw = (z_m - self._z_prev[0]) / (t - self._z_prev[1])
            self._vz_f += 0.1 * (raw - self._vz_f)
        self._z_prev = (z_m, t)
        h = self.config.hover
        ok = (
            self.controlling
            and abs(z_m - self.law.z_ref_m) <= h.tolerance_m
            and abs(self._vz_f) <= h.max_speed_m_s
        )
        if not ok:
            self._steady_since = None
        elif self._steady_since is None:
            self._steady_since = t
        self.hovering = self._steady_since is not None and t - self._steady_since >= h.steady_s

    async def _telemetry_loop(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            t = time.monotonic()
            self.flightlog.write("/telemetry", t, {**self.vehicle.state.to_log(), "t_s": t})

    def _trigger_failsafe(self, reason: str) -> None:
        self.failsafe = reason
        self.controlling = False
        self._offboard_confirmed = False
        self.hovering = False
        self.law.set_dob("none")
        age = self.mocap.age_s()
        action = self.config.failsafe.stale_mocap_action if reason == "stale_mocap" else "hold"
        self.log_event(
            time.monotonic(),
            "failsafe",
            reason=reason,
            flight_mode=self.vehicle.state.flight_mode,
            action=action,
            mocap_age_s=None if math.isinf(age) else age,
        )
        log.error("failsafe: %s; handing control back to the autopilot", reason)
        self._failsafe_wakeup.set()

    async def _failsafe_loop(self) -> None:
        while True:
            await self._failsafe_wakeup.wait()
            self._failsafe_wakeup.clear()
            try:
                if (
                    self.failsafe == "stale_mocap"
                    and self.config.failsafe.stale_mocap_action == "land"
                ):
                    await self.vehicle.land()
                else:
                    await self.vehicle.stop_offboard_hold()
            except Exception as exc:
                log.error("failsafe action failed: %s", exc)

    async def _link_loop(self) -> None:
        vehicle = self.vehicle
        while True:
            await vehicle.link_changed.wait()
            vehicle.link_changed.clear()
            t = time.monotonic()
            if not vehicle.link_up:
                was = self.controlling
                self.controlling = False
                self._offboard_confirmed = False
                self.hovering = False
                self.failsafe = "link_lost"
                self.log_event(t, "failsafe", reason="link_lost", was_controlling=was)
                self._resume_after = was
                continue
            self.log_event(t, "link_restored", reconnects=vehicle.reconnects)
            resume = getattr(self, "_resume_after", False)
            if self.failsafe == "link_lost":
                self.failsafe = None
            if resume and not self.config.failsafe.resume_offboard_after_reconnect:
                # Not resuming: make sure the autopilot holds and MAVSDK stops streaming.
                self._failsafe_wakeup.set()
            if resume and self.config.failsafe.resume_offboard_after_reconnect:
                try:
                    await self._enter_offboard(self.law.z_ref_m)
                    self.log_event(time.monotonic(), "mode", action="offboard_resumed")
                except Exception as exc:
                    log.error("resuming offboard after reconnect failed: %s", exc)

    # ------------------------------------------------------------------ flight sequencing
    async def _enter_offboard(self, z_ref_m: float) -> None:
        rp = self.mocap.latest
        assert rp is not None
        p = rp.pose
        _, _, _, _, _, yaw = pose_to_ned(p)
        # The configured DOB (control.dob) runs from offboard entry, as the drop will fly it:
        # engage() starts it at zero state, and a hybrid drop keeps its state (begin_drop).
        self.law.set_dob(self.config.control.dob)
        self.law.set_reference(z_ref_m=z_ref_m, x_m=p.x_m, y_m=p.y_m, yaw_deg=math.degrees(yaw))
        # Bumpless: start the altitude integrator from the thrust the autopilot is commanding
        # right now (its ATTITUDE_TARGET), not from MPC_THR_HOVER (which ignores the payload).
        thrust_mode = self.config.control.mode == "thrust"
        commanded = self.vehicle.commanded_thrust() if thrust_mode else None
        thrust0 = self.vehicle.hover_thrust if commanded is None else commanded
        self.law.engage(z_m=p.z_m, xy_m=(p.x_m, p.y_m), thrust_norm=thrust0)
        self._offboard_confirmed = False
        self.log_event(time.monotonic(), "mode", action="engage", engage_thrust=thrust0)
        self.controlling = True  # setpoints stream from the next pose on
        await asyncio.sleep(0.3)  # > 2 Hz before the switch (30 setpoints at 100 Hz)
        await self.vehicle.start_offboard()
        async with asyncio.timeout(3.0):
            await _wait_until(lambda: self.vehicle.state.flight_mode == "OFFBOARD")
        self._offboard_confirmed = True
        self.log_event(
            time.monotonic(),
            "mode",
            action="offboard",
            z_ref_m=z_ref_m,
            engage_thrust=thrust0,
            engage_thrust_source="ATTITUDE_TARGET" if commanded is not None else "hover_param",
        )

    def _above(self, z_m: float) -> bool:
        lp = self.mocap.latest
        return lp is not None and lp.pose.z_m >= z_m

    def _near(self, z_m: float, tol_m: float, max_speed_m_s: float) -> bool:
        lp = self.mocap.latest
        return (
            lp is not None
            and abs(lp.pose.z_m - z_m) <= tol_m
            and abs(self._vz_f) <= max_speed_m_s
            and self._mocap_fresh()
        )

    def _mocap_fresh(self) -> bool:
        return self.mocap.age_s() <= self.config.failsafe.stale_mocap_timeout_s

    async def takeoff(self, req: TakeoffRequest) -> dict[str, Any]:
        if self.busy:
            return _refuse("busy", f"{self.busy} in progress")
        if not self._mocap_fresh():
            return _refuse("failsafe", "no fresh mocap pose")
        if not self.vehicle.link_up:
            return _refuse("failsafe", "MAVLink link down")
        self.busy = "takeoff"
        h = self.config.hover
        try:
            async with asyncio.timeout(h.takeoff_timeout_s):
                st = self.vehicle.state
                if not st.armed or st.landed_state == "ON_GROUND":
                    assert self.mocap.latest is not None
                    self._z_ground = self.mocap.latest.pose.z_m
                    await self.vehicle.arm()
                    await self.vehicle.takeoff(req.alt_m)
                    target = self._z_ground + req.alt_m - 0.1
                    await _wait_until(lambda: self._above(target) and st.landed_state == "IN_AIR")
                    # The autopilot's climb has ended: at the altitude and no longer moving.
                    z_alt = self._z_ground + req.alt_m
                    await _wait_until(lambda: self._near(z_alt, h.tolerance_m, h.max_speed_m_s))
                self.failsafe = None
                await self._enter_offboard(self._z_ground + req.alt_m)
                if h.settle_s > 0.0:
                    await asyncio.sleep(h.settle_s)
                await _wait_until(lambda: self.hovering)
        except TimeoutError:
            return {**_refuse("aborted", "takeoff did not settle in time"), "accepted": True}
        except Exception as exc:
            log.exception("takeoff failed")
            return {**_refuse("aborted", f"takeoff failed: {exc}"), "accepted": True}
        finally:
            self.busy = None
        return {"accepted": True, "completed": True, "code": "ok", "error": None}

    async def drop(self, req: DropRequest) -> dict[str, Any]:
        return await run_drop(self, req.mass_kg, req.dob, req.method)

    async def goto(self, req: GotoRequest) -> dict[str, Any]:
        """Fly to ``(x_m, y_m)`` (mocap frame) at ``alt_m`` above the take-off point.

        The hold point moves along a straight line at ``hover.goto_speed_m_s`` (a ramp, so the
        baseline controller is never handed a step), then the vehicle must hover steadily at
        the goal within ``hover.tolerance_m`` in xy and z.
        """
        if self.busy:
            return _refuse("busy", f"{self.busy} in progress")
        if not self.controlling or self.failsafe is not None:
            return _refuse("not_offboard", "goto needs the daemon in control (take off first)")
        self.busy = "goto"
        h, law = self.config.hover, self.law
        x0, y0 = law.reference_xy_m
        z0 = law.z_ref_m
        z1 = z0 if req.alt_m is None else self._z_ground + req.alt_m
        dist_m = math.dist((x0, y0, z0), (req.x_m, req.y_m, z1))
        duration_s = dist_m / h.goto_speed_m_s
        try:
            async with asyncio.timeout(duration_s + h.takeoff_timeout_s):
                t0 = time.monotonic()
                while True:
                    f = 1.0 if duration_s <= 0.0 else min(1.0, (time.monotonic() - t0) / duration_s)
                    law.set_reference(
                        z_ref_m=z0 + f * (z1 - z0),
                        x_m=x0 + f * (req.x_m - x0),
                        y_m=y0 + f * (req.y_m - y0),
                        yaw_deg=law.yaw_deg,
                    )
                    if f >= 1.0:
                        break
                    await asyncio.sleep(0.02)
                    if self.failsafe is not None or not self.controlling:
                        return {**_refuse("aborted", "control lost during goto"), "accepted": True}

                def arrived() -> bool:
                    lp = self.mocap.latest
                    return (
                        lp is not None
                        and self.hovering
                        and math.hypot(lp.pose.x_m - req.x_m, lp.pose.y_m - req.y_m)
                        <= h.tolerance_m
                    )

                await _wait_until(arrived)
        except TimeoutError:
            return {**_refuse("aborted", "goto did not arrive in time"), "accepted": True}
        finally:
            self.busy = None
        self.log_event(time.monotonic(), "mode", action="goto", x_m=req.x_m, y_m=req.y_m)
        return {"accepted": True, "completed": True, "code": "ok", "error": None}

    async def land(self, req: LandRequest) -> dict[str, Any]:
        if self.busy:
            return _refuse("busy", f"{self.busy} in progress")
        self.busy = "land"
        try:
            self.controlling = False
            self.hovering = False
            self.law.set_dob("none")
            if self.vehicle.state.flight_mode == "OFFBOARD":
                with contextlib.suppress(Exception):
                    await self.vehicle.offboard.stop()
            await self.vehicle.land()
            self.log_event(time.monotonic(), "mode", action="land")
            async with asyncio.timeout(self.config.hover.takeoff_timeout_s):
                await _wait_until(lambda: self.vehicle.state.landed_state == "ON_GROUND")
            self.failsafe = None
        except Exception as exc:
            log.exception("land failed")
            return {**_refuse("aborted", f"land failed: {exc}"), "accepted": True}
        finally:
            self.busy = None
        return {"accepted": True, "completed": True, "code": "ok", "error": None}

    async def status(self, req: StatusRequest) -> dict[str, Any]:
        st = self.vehicle.state
        lp = self.mocap.latest
        return {
            "accepted": True,
            "completed": True,
            "code": "ok",
            "armed": st.armed,
            "flight_mode": st.flight_mode,
            "landed_state": st.landed_state,
            "alt_m": None if lp is None else lp.pose.z_m - self._z_ground,
            "hovering": self.hovering,
            "payload_released": self.payload_released,
            "payload_state": self.payload_state.payload.value,
            "failsafe": self.failsafe,
            "log": str(self.log_path) if self.log_path else None,
            "controlling": self.controlling,
            "busy": self.busy,
            "mode": self.config.control.mode,
            "dob": self.law.dob_mode,
            "autopilot": self.vehicle.autopilot,
            "hover_thrust": self.vehicle.hover_thrust,
            "link_up": self.vehicle.link_up,
            "reconnects": self.vehicle.reconnects,
            "mocap_age_s": None if lp is None else self.mocap.age_s(),
            "mocap": self.mocap.stats(),
            "samples": self.samples,
            "missed_samples": self.law.missed_samples,
            "caught_up_samples": self.caught_up_samples,
            "setpoints_sent": self.vehicle.setpoints_sent,
            "vision_sent": self.vehicle.vision_sent,
            "torch_loaded": "torch" in sys.modules,
            "loop_iterations": self.loop_iterations,
            "watchdog": {
                "enabled": self.watchdog.enabled,
                "pings_sent": self.watchdog.pings_sent,
                "pings_withheld": self.watchdog.pings_withheld,
            },
            "autopilot_thrust": self.vehicle.autopilot_thrust,
        }
