"""The control loop: every mocap frame through the flight sequencer, event-driven at the mocap
rate, plus the checks that must run every iteration (stale mocap, a flight mode the daemon did
not command) and the systemd watchdog feed.

Liveness: setpoints leave only from :meth:`FlightSequencer.step` here (raw MAVLink, nothing
re-sends them; :mod:`companion.daemon.vehicle_link`), so if this loop stops stepping (a hung
event loop, a blocking call) the autopilot gets no setpoint from the next sample on and its own
offboard-loss failsafe (PX4 COM_OF_LOSS_T) fires, whether or not systemd's watchdog is there to
restart the daemon. Nor does it resume when the loop runs again: an iteration that starts more
than ``failsafe.max_loop_gap_s`` after the previous one (the loop wakes at least every
``stale_mocap_timeout_s``) ends control (``loop_stalled``) before anything is stepped, since
PX4 returns to offboard by itself when setpoints reappear after its failsafe."""

from __future__ import annotations

import asyncio
import logging
import time

from companion.config import CompanionConfig
from companion.daemon.failsafe import Failsafe
from companion.daemon.hover import HoverDetector
from companion.daemon.mocap_input import MocapInput
from companion.daemon.vehicle_link import VehicleLink
from companion.daemon.watchdog import Watchdog
from companion.flight.sequencer import FlightSequencer, Phase
from companion.flight.vehicle import Frame
from companion.flightlog.recorder import FlightRecorder

__all__ = ["ControlLoop"]

log = logging.getLogger(__name__)


class ControlLoop:
    """:meth:`run` waits for mocap frames and steps them all (the discrete-time filters see
    every sample; only the newest frame's setpoint is sent). The watchdog is fed once per
    iteration (a batch of frames or a stale-mocap timeout), so a stalled loop stops the
    ``WATCHDOG=1`` pings."""

    def __init__(
        self,
        *,
        config: CompanionConfig,
        mocap: MocapInput,
        sequencer: FlightSequencer,
        link: VehicleLink,
        failsafe: Failsafe,
        hover: HoverDetector,
        watchdog: Watchdog,
        recorder: FlightRecorder,
    ) -> None:
        self.config = config
        self.mocap = mocap
        self.sequencer = sequencer
        self.link = link
        self.failsafe = failsafe
        self.hover = hover
        self.watchdog = watchdog
        self.recorder = recorder
        #: Set after the first iteration (then systemd gets ``READY=1``).
        self.running = asyncio.Event()
        #: Set after every batch of frames while a drop window is complete.
        self.window_done = asyncio.Event()
        self.samples = 0
        self.loop_iterations = 0
        #: Frames stepped without a setpoint of their own (a backlog of mocap frames).
        self.caught_up_samples = 0
        #: The longest gap between two iterations that ended control (s).
        self.max_gap_s = 0.0
        #: The longest time between two stepped batches while controlling (s, loop clock).
        self.max_sample_gap_s = 0.0
        self._stall_s = 0.0

    def request_stall(self, duration_s: float) -> None:
        """Test hook (``debug.allow_stall``): the next iteration blocks the whole event loop
        for ``duration_s`` (a hung loop: no setpoint, no watchdog feed, no mission reply)."""
        self._stall_s = duration_s
        self.mocap.wake()

    def _mode_taken(self) -> bool:
        """The autopilot or the pilot has taken the mode: in offboard the autopilot reports
        another mode, or (in any phase) a mode the daemon did not command appeared."""
        mode = self.link.state.flight_mode
        if self.sequencer.phase is Phase.OFFBOARD and mode not in ("OFFBOARD", "UNKNOWN"):
            return True
        return self.link.authority.overridden_by is not None

    async def run(self) -> None:
        timeout_s = self.config.failsafe.stale_mocap_timeout_s
        max_gap_s = self.config.failsafe.max_loop_gap_s
        seq, fs, law = self.sequencer, self.failsafe, self.sequencer.law
        t_prev_s = time.monotonic()
        t_prev_step_s: float | None = None  # the last stepped batch while controlling
        while True:
            batch = await self.mocap.wait_poses(timeout_s)
            t_s = time.monotonic()
            gap_s, t_prev_s = t_s - t_prev_s, t_s
            if gap_s > max_gap_s and seq.controlling and fs.reason is None:
                self.max_gap_s = max(self.max_gap_s, gap_s)
                fs.trigger("loop_stalled")  # before this batch could send anything
            self.watchdog.feed()  # every iteration: liveness of the loop, not of the mocap
            self.loop_iterations += 1
            self.running.set()
            if self._stall_s > 0.0:  # debug.allow_stall test hook: a stuck control loop
                stall_s, self._stall_s = self._stall_s, 0.0
                log.warning("debug stall: event loop blocked for %.2f s", stall_s)
                self.recorder.event(time.monotonic(), "debug_stall", duration_s=stall_s)
                # Deliberately blocking: the hook stands for a hung event loop.
                time.sleep(stall_s)  # noqa: ASYNC251
                continue
            if not batch:
                # Decide on the pose's age, not on the wait: after the loop was blocked (GIL,
                # load) the timeout can fire before a pose that has just arrived is delivered.
                if seq.controlling and fs.reason is None and self.mocap.age_s() > timeout_s:
                    fs.trigger("stale_mocap")
                continue
            if seq.controlling and fs.reason is None and self._mode_taken():
                fs.trigger("offboard_lost")
            if seq.controlling:
                if t_prev_step_s is not None and t_s - t_prev_step_s > self.max_sample_gap_s:
                    self.max_sample_gap_s = t_s - t_prev_step_s
                t_prev_step_s = t_s
            else:
                t_prev_step_s = None
            self.caught_up_samples += len(batch) - 1
            # Nothing is stepped or sent while the link is down or a failsafe is being handled.
            commanding = self.link.link_up and fs.reason is None
            seq.step([Frame(pose=rp.pose, t_s=rp.t_rx_s) for rp in batch], commanding=commanding)
            self.samples += len(batch)
            z_ref_m = law.z_ref_m
            for rp in batch:
                self.hover.update(
                    z_m=rp.pose.z_m,
                    t_capture_s=self.mocap.capture_time_s(rp.pose),
                    z_ref_m=z_ref_m,
                )
            if law.drop_window_done:
                self.window_done.set()
