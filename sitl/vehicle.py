"""In-process simulated vehicle: plant + autopilot + mocap, driven by ``step(dt_s)``.

This is the API the MAVLink endpoint (``sitl/mavlink_endpoint.py``) translates to; it opens no
sockets and runs faster than real time. All times are the simulation clock ``time_s`` (s);
positions are NED metres except :meth:`SimVehicle.mocap_poses`, which returns the VICON z-up
frame (x forward = north, y left = −east, z up = −down).

>>> v = SimVehicle(PlantConfig())
>>> v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])       # arm
0
>>> v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])      # take off to 1 m above home
0
>>> v.step(12.0)
>>> s = v.state()
>>> s.flight_mode, abs(-s.position_ned_m[2] - 1.0) < 0.05
('hold', True)
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from companion.wire.frames import ned_to_mocap, quat_from_euler
from companion.wire.pose import Pose
from sitl import mav
from sitl.ardupilot import ArduPilotAutopilot
from sitl.autopilot import Behaviour
from sitl.config import PlantConfig
from sitl.params import ParamStore
from sitl.plant import QuadPlant
from sitl.px4 import Px4Autopilot

__all__ = ["SimVehicle", "VehicleState"]

_VISION_LOST_S = 0.5


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Snapshot of the simulated vehicle (NED frame, SI units)."""

    time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    acceleration_ned_m_s2: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    armed: bool
    custom_mode: int
    base_mode: int
    system_status: int
    flight_mode: str
    landed_state: int
    in_contact: bool
    payload_attached: bool
    mass_kg: float
    thrust_norm: float
    hover_thrust_used: float
    hover_thrust_true: float
    battery_voltage_v: float
    vision_pose_count: int
    vision_last_time_s: float | None


class SimVehicle:
    """Plant + PX4/ArduPilot emulation + VICON emulation, stepped by the caller.

    Args:
        plant: physical parameters.
        autopilot: ``"px4"`` or ``"ardupilot"`` flavour.
        system_id: MAVLink system id the endpoint should use (stored only).
        hover_thrust_estimator: PX4: use the hover-thrust estimator (sets MPC_USE_HTE=1).
        home_alt_amsl_m: home altitude AMSL, m (NAV_TAKEOFF param7 is relative to it).
        mocap_epoch_offset_us: added to the sim clock for ``Pose.t_us``, µs.
    """

    def __init__(self, plant: PlantConfig, *, autopilot: Literal["px4", "ardupilot"] = "px4",
                 system_id: int = 1, hover_thrust_estimator: bool = False,
                 home_alt_amsl_m: float = 0.0, mocap_epoch_offset_us: int = 0) -> None:
        self.config = plant
        self.system_id = system_id
        self.events: list[dict[str, Any]] = []
        self.plant = QuadPlant(plant)
        self.autopilot: Px4Autopilot | ArduPilotAutopilot
        if autopilot == "px4":
            self.autopilot = Px4Autopilot(self.plant, events=self.events,
                                          use_hover_estimator=hover_thrust_estimator,
                                          home_alt_amsl_m=home_alt_amsl_m)
        elif autopilot == "ardupilot":
            self.autopilot = ArduPilotAutopilot(self.plant, events=self.events,
                                                use_hover_estimator=hover_thrust_estimator)
        else:
            raise ValueError(f"autopilot must be 'px4' or 'ardupilot', not {autopilot!r}")
        self.autopilot_name = autopilot
        self.mocap_epoch_offset_us = mocap_epoch_offset_us
        self._target_time_s = 0.0
        rate = plant.physics_rate_hz
        self._tick_ratio = rate / plant.position_control_rate_hz
        self._mocap_ratio = rate / plant.mocap_rate_hz
        self._k_tick = 0
        self._k_mocap = 0
        self._next_tick_step = 0
        self._next_mocap_step = 0
        self._mocap_rng = random.Random(plant.seed * 104729 + 3)
        self._mocap_queue: deque[tuple[float, Pose]] = deque()
        self._mocap_seq = 0
        self._dropout_until_s = -math.inf
        self._vision_count = 0
        self._vision_last_s: float | None = None
        self._vision_lost = True
        self.last_vision_pose: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Simulation time, s."""
        return self.plant.time_s

    @property
    def params(self) -> ParamStore:
        """The autopilot's parameter store (PX4 or ArduPilot names)."""
        return self.autopilot.params

    def step(self, dt_s: float) -> None:
        """Advance physics, autopilot and mocap by ``dt_s`` seconds (≥ 0)."""
        if not math.isfinite(dt_s) or dt_s < 0.0:
            raise ValueError(f"dt_s must be finite and ≥ 0, got {dt_s!r}")
        self._target_time_s += dt_s
        plant = self.plant
        target = math.floor(self._target_time_s / plant.dt_s + 1e-9)
        while plant.steps < target:
            if plant.steps == self._next_tick_step:
                self._tick()
                self._k_tick += 1
                self._next_tick_step = round(self._k_tick * self._tick_ratio)
            if plant.steps == self._next_mocap_step:
                self._capture_mocap()
                self._k_mocap += 1
                self._next_mocap_step = round(self._k_mocap * self._mocap_ratio)
            n = min(target, self._next_tick_step, self._next_mocap_step) - plant.steps
            if n > 0:
                plant.advance(n)

    def _tick(self) -> None:
        self.autopilot.tick()
        if (not self._vision_lost and self._vision_last_s is not None
                and self.time_s - self._vision_last_s > _VISION_LOST_S):
            self._vision_lost = True
            self.events.append({"time_s": round(self.time_s, 6), "kind": "vision_lost",
                                "count": self._vision_count})

    # ------------------------------------------------------------------ MAVLink entry points
    def handle_command_long(self, command: int, params: Sequence[float]) -> int:
        """Handle a COMMAND_LONG; returns a MAV_RESULT (never raises).

        Long-running commands (PX4 DO_GRIPPER) return IN_PROGRESS (5); their final result is
        returned later by :meth:`pop_command_acks`. REQUEST_MESSAGE, SET_MESSAGE_INTERVAL and
        other commands the vehicle does not implement return UNSUPPORTED (3).
        """
        try:
            vals = [float(v) for v in list(params)[:7]]
        except (TypeError, ValueError):
            return mav.MAV_RESULT_DENIED
        try:
            result = self.autopilot.handle_command(int(command), vals)
        except Exception as exc:  # never let a malformed command escape to the endpoint
            self.events.append({"time_s": round(self.time_s, 6), "kind": "command_error",
                                "command": int(command), "error": repr(exc)})
            return mav.MAV_RESULT_FAILED
        self.events.append({"time_s": round(self.time_s, 6), "kind": "command",
                            "command": int(command), "result": result})
        return result

    def pop_command_acks(self) -> list[tuple[int, int]]:
        """Final ``(command, MAV_RESULT)`` acks of long-running commands since the last call."""
        return self.autopilot.pop_acks()

    def set_attitude_target(self, *, q_wxyz: Sequence[float], thrust_norm: float,
                            type_mask: int = 0) -> None:
        """SET_ATTITUDE_TARGET: attitude quaternion (NED/FRD, w first), thrust 0..1.

        Body rates are ignored. ArduPilot: with GUID_OPTIONS bit 3 the thrust is thrust,
        otherwise 0.5 = hold altitude, 0/1 = full descent/climb rate.
        """
        q = tuple(float(c) for c in q_wxyz)
        if len(q) != 4:
            return
        self.autopilot.set_attitude_target((q[0], q[1], q[2], q[3]), float(thrust_norm),
                                           int(type_mask))

    def set_position_target_local_ned(self, *, x_m: float = math.nan, y_m: float = math.nan,
                                      z_m: float = math.nan, vx_m_s: float = math.nan,
                                      vy_m_s: float = math.nan, vz_m_s: float = math.nan,
                                      afx: float = math.nan, afy: float = math.nan,
                                      afz: float = math.nan, yaw_rad: float = math.nan,
                                      type_mask: int = 0) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED; m, m/s, m/s², rad)."""
        self.autopilot.set_position_target(
            (float(x_m), float(y_m), float(z_m)), (float(vx_m_s), float(vy_m_s), float(vz_m_s)),
            (float(afx), float(afy), float(afz)), float(yaw_rad), int(type_mask))

    def receive_vision_pose(self, *, x_ned_m: float, y_ned_m: float, z_ned_m: float,
                            roll_rad: float = 0.0, pitch_rad: float = 0.0,
                            yaw_rad: float = 0.0, usec: int = 0) -> None:
        """Record a VISION_POSITION_ESTIMATE arriving (counted; first/resumed → event)."""
        del roll_rad, pitch_rad, yaw_rad, usec
        self._vision_count += 1
        self._vision_last_s = self.time_s
        self.last_vision_pose = (float(x_ned_m), float(y_ned_m), float(z_ned_m))
        if self._vision_lost:
            self._vision_lost = False
            kind = "vision_started" if self._vision_count == 1 else "vision_resumed"
            self.events.append({"time_s": round(self.time_s, 6), "kind": kind})

    # ------------------------------------------------------------------ mocap
    def _capture_mocap(self) -> None:
        self._mocap_seq = (self._mocap_seq + 1) & 0xFFFFFFFF
        t = self.time_s
        if t < self._dropout_until_s:
            return
        p = self.plant
        sd = self.config.mocap_noise_m
        g = self._mocap_rng.gauss
        nx, ny, nz = (g(0.0, sd), g(0.0, sd), g(0.0, sd)) if sd > 0 else (0.0, 0.0, 0.0)
        x, y, z, qw, qx, qy, qz = ned_to_mocap(p.x_m, p.y_m, p.z_m,
                                               p.roll_rad, p.pitch_rad, p.yaw_rad)
        pose = Pose(seq=self._mocap_seq, t_us=round(t * 1e6), x_m=x + nx,
                    y_m=y + ny, z_m=z + nz, qw=qw, qx=qx, qy=qy, qz=qz)
        self._mocap_queue.append((t + self.config.mocap_latency_s, pose))

    def mocap_poses(self, *, epoch_offset_us: int | None = None) -> list[Pose]:
        """VICON samples (z up) whose latency has elapsed since the last call.

        ``t_us`` is the capture time on the sim clock plus ``epoch_offset_us`` (default: the
        constructor's ``mocap_epoch_offset_us``). ``seq`` counts frames; dropped frames leave
        gaps.
        """
        off = self.mocap_epoch_offset_us if epoch_offset_us is None else epoch_offset_us
        out: list[Pose] = []
        now = self.time_s + 1e-9
        q = self._mocap_queue
        while q and q[0][0] <= now:
            pose = q.popleft()[1]
            out.append(Pose(seq=pose.seq, t_us=pose.t_us + off, x_m=pose.x_m, y_m=pose.y_m,
                            z_m=pose.z_m, qw=pose.qw, qx=pose.qx, qy=pose.qy, qz=pose.qz))
        return out

    def mocap_dropout(self, duration_s: float) -> None:
        """Fault: no mocap frames are captured for ``duration_s`` seconds from now."""
        self._dropout_until_s = self.time_s + max(float(duration_s), 0.0)
        self.events.append({"time_s": round(self.time_s, 6), "kind": "mocap_dropout",
                            "duration_s": float(duration_s)})

    # ------------------------------------------------------------------ state
    def hover_thrust_true(self) -> float:
        """Normalised thrust that balances the current mass in level hover (plant truth)."""
        return self.plant.hover_thrust_true()

    def heartbeat_fields(self) -> tuple[int, int, int, int, int]:
        """``(type, autopilot, base_mode, custom_mode, system_status)`` for HEARTBEAT."""
        ap = self.autopilot
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if ap.armed else mav.MAV_STATE_STANDBY
        return mav.MAV_TYPE_QUADROTOR, ap.autopilot_type, base, ap.custom_mode, status

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        ap = self.autopilot
        if ap.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if ap.behaviour == Behaviour.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if ap.behaviour == Behaviour.LAND:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def state(self) -> VehicleState:
        """Current snapshot."""
        p, ap = self.plant, self.autopilot
        _, _, base, custom, status = self.heartbeat_fields()
        return VehicleState(
            time_s=p.time_s,
            position_ned_m=(p.x_m, p.y_m, p.z_m),
            velocity_ned_m_s=(p.vx_m_s, p.vy_m_s, p.vz_m_s),
            acceleration_ned_m_s2=(p.ax_m_s2, p.ay_m_s2, p.az_m_s2),
            q_wxyz=quat_from_euler(p.roll_rad, p.pitch_rad, p.yaw_rad),
            roll_rad=p.roll_rad, pitch_rad=p.pitch_rad, yaw_rad=p.yaw_rad,
            armed=ap.armed, custom_mode=custom, base_mode=base, system_status=status,
            flight_mode=ap.mode, landed_state=self.landed_state(), in_contact=p.in_contact,
            payload_attached=p.payload_attached, mass_kg=p.mass_kg,
            thrust_norm=p.thrust_cmd_norm, hover_thrust_used=ap.hover_thrust(),
            hover_thrust_true=p.hover_thrust_true(), battery_voltage_v=p.battery_voltage_v(),
            vision_pose_count=self._vision_count, vision_last_time_s=self._vision_last_s,
        )
