"""The in-process adapter: the SITL vehicle (``sitl.vehicle.SimVehicle``) stepped in this
process at the law's sample time, faster than real time, flown by the flight sequencer.

:class:`SimFlightVehicle` is the :class:`~companion.flight.vehicle.FlightVehicle` of a
``SimVehicle`` (its MAVLink-level entry points, no sockets); :class:`SimFlight` steps the
simulation, hands every step's mocap frames to the sequencer and runs the actions a flight
script scheduled, before that step's control; :class:`SimRecorder` keeps every message in
memory and optionally writes the same MCAP topics the daemon writes (through the same
:class:`~companion.flightlog.recorder.FlightRecorder`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.control.law import ControlLaw, Setpoint
from companion.flight.sequencer import FlightSequencer, Phase
from companion.flight.vehicle import Frame
from companion.flightlog.recorder import FlightRecorder
from companion.wire.frames import quat_from_euler
from companion.wire.pose import Pose
from sitl import mav
from sitl.vehicle import SimVehicle

__all__ = ["SimFlight", "SimFlightVehicle", "SimRecorder", "telemetry_record"]

_PX4_OFFBOARD = 6
_LANDED = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
#: ``SET_POSITION_TARGET_LOCAL_NED`` type mask: position only (ignore vel, acc, yaw rate).
_POSITION_ONLY = 0b0000_1111_1111_1000
_TELEMETRY_PERIOD_S = 0.05


class SimFlightVehicle:
    """A ``SimVehicle`` (PX4 flavour) as the sequencer's vehicle."""

    def __init__(self, sim: SimVehicle) -> None:
        self.sim = sim
        self._hover_thrust = float(sim.params.get("MPC_THR_HOVER"))
        #: MAV_RESULT of the last release command (the immediate answer).
        self.release_result: int | None = None

    @property
    def hover_thrust(self) -> float:
        return self._hover_thrust

    def commanded_thrust(self) -> float | None:
        return self.sim.state().thrust_norm

    def send_setpoint(self, setpoint: Setpoint) -> None:
        """``SET_ATTITUDE_TARGET`` (thrust mode) or ``SET_POSITION_TARGET_LOCAL_NED``."""
        sp, v = setpoint, self.sim
        if sp.mode == "thrust":
            q = quat_from_euler(
                math.radians(sp.roll_deg), math.radians(sp.pitch_deg), math.radians(sp.yaw_deg)
            )
            v.set_attitude_target(q_wxyz=q, thrust_norm=sp.thrust_norm)
        else:
            v.set_position_target_local_ned(
                x_m=sp.x_ned_m,
                y_m=sp.y_ned_m,
                z_m=sp.z_ned_m,
                yaw_rad=math.radians(sp.yaw_deg),
                type_mask=_POSITION_ONLY,
            )

    def forward_pose(self, pose: Pose) -> None:
        self.sim.receive_vision_pose(x_ned_m=pose.x_m, y_ned_m=-pose.y_m, z_ned_m=-pose.z_m)

    def request_offboard(self) -> None:
        r = self.sim.handle_command_long(mav.MAV_CMD_DO_SET_MODE, [1, _PX4_OFFBOARD, 0, 0, 0, 0, 0])
        if r != 0:
            raise RuntimeError(f"SITL refused offboard (MAV_RESULT {r})")

    def in_offboard(self) -> bool:
        return self.sim.state().flight_mode == "offboard"

    def release_payload(self) -> None:
        self.release_result = self.sim.handle_command_long(
            mav.MAV_CMD_DO_GRIPPER, [1, 0, 0, 0, 0, 0, 0]
        )


def telemetry_record(v: SimVehicle) -> dict[str, Any]:
    """The ``/telemetry`` fields of the vehicle's state now."""
    s = v.state()
    return {
        "armed": s.armed,
        "flight_mode": s.flight_mode.upper(),
        "landed_state": _LANDED.get(s.landed_state, "UNDEFINED"),
        "x_ned_m": s.position_ned_m[0],
        "y_ned_m": s.position_ned_m[1],
        "z_ned_m": s.position_ned_m[2],
        "vz_ned_m_s": s.velocity_ned_m_s[2],
        "roll_deg": math.degrees(s.roll_rad),
        "pitch_deg": math.degrees(s.pitch_rad),
        "yaw_deg": math.degrees(s.yaw_rad),
    }


class SimRecorder:
    """Keeps every message in memory (per topic) and, if a path is given, writes the MCAP
    log; :class:`SimFlight` logs the sequencer's samples into it through the daemon's
    :class:`~companion.flightlog.recorder.FlightRecorder`."""

    def __init__(self, path: Path | None = None, config_snapshot: dict[str, Any] | None = None):
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self._writer: Any = None
        if path is not None:
            from companion.flightlog import FlightLogWriter

            self._writer = FlightLogWriter(
                path,
                config_snapshot=config_snapshot or {},
                background=False,
                fsync=False,
                overwrite=True,
                rotate_bytes=None,
            )
            self._writer.start()

    def write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        msg = {"t_s": t_s, **msg}
        self.messages.setdefault(topic, []).append(msg)
        if self._writer is not None:
            self._writer.write(topic, t_s, msg)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


#: A scheduled action: called with the step's time and frames before the step's control;
#: returns ``False`` to be tried again at the next step (e.g. engage needs a frame).
Action = Callable[[float, list[Frame]], bool]


class SimFlight:
    """One in-process flight: ``SimVehicle`` + :class:`FlightSequencer` over ``law``.

    Per step of ``law.dt_s``: the simulation advances; ``/telemetry`` is logged every 50 ms
    and release acks as ``release_ack`` events; the mocap poses that became due are the
    step's frames (stamped with the simulation clock); the actions due run; the sequencer
    steps the frames.
    """

    def __init__(
        self,
        *,
        vehicle: SimVehicle,
        law: ControlLaw,
        recorder: SimRecorder | None = None,
        on_phase: Callable[[Phase, float], None] | None = None,
        on_release_ack: Callable[[int], None] | None = None,
    ) -> None:
        self.sim = vehicle
        #: Called with the final MAV_RESULT of a deferred release ack, before the step's
        #: control (as the daemon learns it between two samples).
        self.on_release_ack = on_release_ack
        self.vehicle = SimFlightVehicle(vehicle)
        self.law = law
        self.recorder = recorder
        self.sequencer = FlightSequencer(
            law=law,
            vehicle=self.vehicle,
            recorder=None if recorder is None else FlightRecorder(recorder),
            on_phase=on_phase,
        )
        self.release_ack: int | None = None
        self._actions: list[tuple[float, Action]] = []
        self._n_telemetry = 0

    def take_off(self, alt_m: float) -> None:
        """Arm and ``NAV_TAKEOFF`` to ``alt_m`` (the autopilot climbs and holds)."""
        v = self.sim
        if v.handle_command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]) != 0:
            raise RuntimeError("SITL refused to arm")
        nan = math.nan
        if v.handle_command_long(mav.MAV_CMD_NAV_TAKEOFF, [nan, 0, 0, nan, nan, nan, alt_m]) != 0:
            raise RuntimeError("SITL refused the take-off")

    def at(self, t_s: float, action: Action) -> None:
        """Run ``action`` at the first step at or after ``t_s`` (simulation clock, s)."""
        self._actions.append((t_s, action))

    def run(self, until: Callable[[float], bool], *, max_t_s: float, what: str) -> None:
        """Step until ``until(t_s)`` holds after a step; ``RuntimeError`` past ``max_t_s``."""
        v, dt, rec = self.sim, self.law.dt_s, self.recorder
        while True:
            v.step(dt)
            t = v.time_s
            if rec is not None and t >= self._n_telemetry * _TELEMETRY_PERIOD_S:
                rec.write("/telemetry", t, telemetry_record(v))
                self._n_telemetry += 1
            for cmd, result in v.pop_command_acks():
                if cmd == mav.MAV_CMD_DO_GRIPPER:
                    self.release_ack = result
                    if self.on_release_ack is not None:
                        self.on_release_ack(result)
                    if rec is not None:
                        rec.write(
                            "/event",
                            t,
                            {
                                "kind": "release_ack",
                                "result": result,
                                "ack": {"command": cmd, "result": result},
                            },
                        )
            frames = [Frame(pose=p, t_s=t) for p in v.mocap_poses()]
            self._run_actions(t, frames)
            self.sequencer.step(frames)
            if until(t):
                return
            if t > max_t_s:
                raise RuntimeError(f"{what} did not complete")

    def _run_actions(self, t_s: float, frames: list[Frame]) -> None:
        due = [a for a in self._actions if t_s >= a[0]]
        if not due:
            return
        for item in due:
            self._actions.remove(item)
            if not item[1](t_s, frames):
                self._actions.append((t_s, item[1]))
