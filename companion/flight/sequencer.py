"""The flight sequencer: engage → stream → offboard → one control step per frame → release at
a frame → hand back.

Sample-driven and synchronous: the caller hands it every mocap frame (:meth:`FlightSequencer.step`)
and decides *when* to engage, release or hand back; the sequencer does *how*, the same way for
the daemon (frames from zenoh, the vehicle behind MAVSDK) and for the in-process flights
(frames from the SITL vehicle, stepped faster than real time). Nothing here sleeps or awaits, so
an in-process flight is deterministic and the daemon's handlers wait on :attr:`phase`.

Phases:

* ``idle``: nothing is commanded (the autopilot flies); frames only reach the log and the
  autopilot's estimator.
* ``streaming``: :meth:`engage` started the law bumplessly at the current pose; a setpoint is
  sent for every frame batch. After ``stream_s`` of frame time (PX4 needs setpoints at more
  than 2 Hz before the switch) offboard is requested.
* ``switching``: offboard requested, the autopilot has not confirmed it yet.
* ``offboard``: the autopilot reports offboard.

A release armed with :meth:`arm_release` fires at the next commanded frame, *before* that
frame's control step: the release command is sent and :meth:`ControlLaw.begin_drop` starts the
drop window (and the hybrid learning signal), so d̂_l[0] plays in that very sample — the
labels' k = 0 (Algorithm 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from companion.control.law import ControlLaw, ControlOutput
from companion.flight.vehicle import FlightVehicle, Frame
from companion.wire.frames import pose_to_ned
from companion.wire.mission import DobSetting
from companion.wire.pose import Pose

__all__ = ["EngageInfo", "FlightSequencer", "InjectionStatus", "Phase", "SampleRecorder"]

#: Setpoints stream this long (frame time, s) before offboard is requested.
STREAM_BEFORE_OFFBOARD_S = 0.3


class Phase(StrEnum):
    IDLE = "idle"
    STREAMING = "streaming"
    SWITCHING = "switching"
    OFFBOARD = "offboard"


@dataclass(frozen=True, slots=True)
class EngageInfo:
    """Where control started: the thrust the law took over (normalised 0..1) and where that
    number came from (``ATTITUDE_TARGET``: what the autopilot commanded; ``hover_param``)."""

    thrust_norm: float
    source: str


class SampleRecorder(Protocol):
    """Where the sequencer reports each frame (the flight log)."""

    def on_pose(self, frame: Frame) -> None:
        """Every frame, controlled or not."""
        ...

    def on_control(self, frame: Frame, out: ControlOutput, *, commanded: bool) -> None:
        """A frame stepped through the law; ``commanded``: its setpoint was sent."""
        ...

    def on_excitation(self, frame: Frame, u: float, z_m: float, r: float, u_a1: float) -> None:
        """A frame with an injected excitation: applied command u (DOB channel), altitude z
        (m), the excitation r and C's output u_a1 (DOB-channel units)."""
        ...


@dataclass(slots=True)
class _Injection:
    """An additive input r(k) on the DOB channel (identification excitation), stopped early
    when the altitude leaves ``z_center_m ± max_excursion_m``."""

    r: NDArray[np.float64]
    z_center_m: float
    max_excursion_m: float
    k: int = 0
    #: Largest |z − z_center_m| seen while injecting, m.
    excursion_m: float = 0.0
    #: Why the injection stopped before its end (``None``: it ran, or runs, to the end).
    aborted: str | None = None
    #: Per injected sample: (applied command u, z m, r, u_a1), DOB-channel units.
    rows: list[tuple[float, float, float, float]] | None = None


@dataclass(frozen=True, slots=True)
class InjectionStatus:
    """Progress of an injection: samples injected of ``n``, the largest altitude excursion
    from its centre (m), and why it stopped early (``None``: not stopped)."""

    samples: int
    n: int
    excursion_m: float
    aborted: str | None

    @property
    def done(self) -> bool:
        return self.aborted is not None or self.samples >= self.n


@dataclass(slots=True)
class _PendingRelease:
    d_l: NDArray[np.float64] | None
    dob: DobSetting
    on_release: Callable[[float], None] | None


def _yaw_deg(pose: Pose) -> float:
    """NED yaw of a z-up mocap pose, degrees."""
    return math.degrees(pose_to_ned(pose)[5])


class FlightSequencer:
    """Sequences one vehicle's flights through ``law``. ``recorder`` receives every frame;
    ``on_phase(phase, t_s)`` is called at every phase change (``t_s`` the frame time)."""

    def __init__(
        self,
        *,
        law: ControlLaw,
        vehicle: FlightVehicle,
        recorder: SampleRecorder | None = None,
        on_phase: Callable[[Phase, float], None] | None = None,
        stream_s: float = STREAM_BEFORE_OFFBOARD_S,
    ) -> None:
        self.law = law
        self.vehicle = vehicle
        self.recorder = recorder
        self.on_phase = on_phase
        self.stream_s = float(stream_s)
        self._phase = Phase.IDLE
        self._offboard_at_s = math.inf
        self._release: _PendingRelease | None = None
        self._injection: _Injection | None = None
        self._last_t_s = -math.inf

    # ------------------------------------------------------------------ state
    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def controlling(self) -> bool:
        """Setpoints are being sent (streaming, switching or offboard)."""
        return self._phase is not Phase.IDLE

    @property
    def release_pending(self) -> bool:
        return self._release is not None

    def _set_phase(self, phase: Phase, t_s: float) -> None:
        if phase is self._phase:
            return
        self._phase = phase
        if self.on_phase is not None:
            self.on_phase(phase, t_s)

    # ------------------------------------------------------------------ commands
    def engage(
        self,
        *,
        z_ref_m: float,
        pose: Pose,
        t_s: float,
        dob: DobSetting,
    ) -> EngageInfo:
        """Start commanding from ``pose`` (the newest frame), bumplessly: hold its xy and yaw,
        take ``z_ref_m`` as the altitude reference and run ``dob`` from here (it starts at
        zero state). In thrust mode the altitude controller starts from the thrust the
        autopilot commands now (it carries the payload's weight), else from the hover
        parameter."""
        law = self.law
        law.set_dob(dob)
        law.set_reference(z_ref_m=z_ref_m, x_m=pose.x_m, y_m=pose.y_m, yaw_deg=_yaw_deg(pose))
        commanded = self.vehicle.commanded_thrust() if law.mode == "thrust" else None
        info = (
            EngageInfo(thrust_norm=self.vehicle.hover_thrust, source="hover_param")
            if commanded is None
            else EngageInfo(thrust_norm=commanded, source="ATTITUDE_TARGET")
        )
        law.engage(z_m=pose.z_m, xy_m=(pose.x_m, pose.y_m), thrust_norm=info.thrust_norm)
        self._offboard_at_s = t_s + self.stream_s
        self._release = None
        self._set_phase(Phase.STREAMING, t_s)
        return info

    def arm_release(
        self,
        *,
        d_l: NDArray[np.float64] | None,
        dob: DobSetting,
        on_release: Callable[[float], None] | None = None,
    ) -> None:
        """Release at the next commanded frame, before its control step, with ``dob`` for the
        drop (``hybrid`` needs ``d_l``, one value per sample from the release, DOB-channel
        units). ``on_release(t_s)`` runs right after the command is sent."""
        if not self.controlling:
            raise RuntimeError("a release needs the sequencer in control")
        if dob == "hybrid" and d_l is None:
            raise ValueError("the hybrid DOB needs a learning signal")
        self._release = _PendingRelease(d_l=d_l, dob=dob, on_release=on_release)

    def cancel_release(self) -> bool:
        """Withdraw a release that has not fired; ``True`` if one was pending."""
        pending, self._release = self._release, None
        return pending is not None

    def inject(self, r: NDArray[np.float64], *, max_excursion_m: float = math.inf) -> None:
        """Add ``r(k)`` to the command of the next ``len(r)`` frames (DOB-channel units) as
        the law's known excitation input (:meth:`ControlLaw.step`); each injected frame is
        recorded in :attr:`injected` and reported to the recorder (``on_excitation``). The
        injection stops (the rest of r dropped) at the first frame whose altitude is more
        than ``max_excursion_m`` from the reference at the start."""
        self._injection = _Injection(
            r=np.asarray(r, dtype=float).ravel(),
            z_center_m=self.law.z_ref_m,
            max_excursion_m=float(max_excursion_m),
            rows=[],
        )

    def stop_injection(self, reason: str) -> bool:
        """Stop a running injection now (``reason`` is kept); ``True`` if one was running."""
        inj = self._injection
        if inj is None or inj.aborted is not None or inj.k >= inj.r.size:
            return False
        inj.aborted = reason
        return True

    @property
    def injection(self) -> InjectionStatus | None:
        """The last injection's progress (``None``: none was started)."""
        inj = self._injection
        if inj is None:
            return None
        return InjectionStatus(inj.k, int(inj.r.size), inj.excursion_m, inj.aborted)

    @property
    def injected(self) -> list[tuple[float, float, float, float]]:
        """Per injected frame: (command u = u_a2 + r, z m, r, u_a1)."""
        return (
            [] if self._injection is None or self._injection.rows is None else self._injection.rows
        )

    @property
    def injection_done(self) -> bool:
        inj = self._injection
        return inj is not None and (inj.k >= inj.r.size or inj.aborted is not None)

    def disengage(self) -> None:
        """Stop commanding now (failsafe, lost link, land, shutdown, a failed entry): no
        further setpoint is sent, a pending release is withdrawn and the DOB is switched off
        (the next :meth:`engage` starts it afresh). What the autopilot does next (hold, land)
        is the caller's command."""
        self._release = None
        self._offboard_at_s = math.inf
        self.stop_injection("control stopped")
        self.law.set_dob(DobSetting.NONE)
        self._set_phase(Phase.IDLE, self._last_t_s)

    # ------------------------------------------------------------------ per frame
    def step(self, frames: Sequence[Frame], *, commanding: bool = True) -> ControlOutput | None:
        """Step a batch of frames (oldest first). While in control every frame steps the law
        (the discrete-time filters see every sample) and the newest one's setpoint is sent;
        the newest pose is forwarded to the autopilot. ``commanding=False`` (the link is down,
        a failsafe is being handled) holds the law and any pending release for this batch:
        nothing is stepped or sent. Returns the newest frame's output (``None`` when nothing
        was stepped)."""
        if not frames:
            return None
        newest = frames[-1]
        out: ControlOutput | None = None
        rec = self.recorder
        stepping = commanding and self._phase is not Phase.IDLE
        for frame in frames:
            commanded = frame is newest
            if stepping:
                if commanded and self._release is not None:
                    self._fire_release(frame.t_s)
                out = self._control(frame, commanded=commanded)
            if rec is not None:
                rec.on_pose(frame)
        self.vehicle.forward_pose(newest.pose)
        self._last_t_s = newest.t_s
        self._advance(newest.t_s)
        return out

    def _control(self, frame: Frame, *, commanded: bool) -> ControlOutput:
        p = frame.pose
        inj = self._injection
        if inj is None or inj.aborted is not None or inj.k >= inj.r.size:
            out = self.law.step(p.z_m, (p.x_m, p.y_m), frame.t_s, seq=p.seq)
            if commanded:
                self.vehicle.send_setpoint(out.setpoint)
            if self.recorder is not None:
                self.recorder.on_control(frame, out, commanded=commanded)
            return out
        excursion_m = abs(p.z_m - inj.z_center_m)
        inj.excursion_m = max(inj.excursion_m, excursion_m)
        r = 0.0
        if excursion_m > inj.max_excursion_m:
            inj.aborted = f"altitude excursion {excursion_m:.3f} m beyond {inj.max_excursion_m:g} m"
        else:
            r = float(inj.r[inj.k])
            inj.k += 1
        out = self.law.step(p.z_m, (p.x_m, p.y_m), frame.t_s, seq=p.seq, excitation=r)
        if commanded:
            self.vehicle.send_setpoint(out.setpoint)
        if self.recorder is not None:
            self.recorder.on_control(frame, out, commanded=commanded)
        if inj.aborted is None:
            row = (out.dob.u_a2, p.z_m, r, out.dob.u_a1)
            if inj.rows is not None:
                inj.rows.append(row)
            if self.recorder is not None:
                self.recorder.on_excitation(frame, *row)
        return out

    def _fire_release(self, t_s: float) -> None:
        rel, self._release = self._release, None
        assert rel is not None
        self.vehicle.release_payload()
        self.law.begin_drop(rel.d_l, rel.dob, t_s)
        if rel.on_release is not None:
            rel.on_release(t_s)

    def _advance(self, t_s: float) -> None:
        if self._phase is Phase.STREAMING and t_s >= self._offboard_at_s:
            self._offboard_at_s = math.inf
            self.vehicle.request_offboard()
            self._set_phase(Phase.SWITCHING, t_s)
        if self._phase is Phase.SWITCHING and self.vehicle.in_offboard():
            self._set_phase(Phase.OFFBOARD, t_s)
