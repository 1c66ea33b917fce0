"""In-process drop flight: SimVehicle + the daemon's ControlLaw at 100 Hz, faster than real time.

One call to :func:`fly_drop` does what the daemon does on a real drone, with the SITL vehicle
(``sitl.vehicle.SimVehicle``) stepped in the same process instead of MAVLink and zenoh:

1. arm, NAV_TAKEOFF to ``hover_alt_m`` (PX4 hold), wait ``takeoff_s``;
2. engage the :class:`~companion.control.law.ControlLaw` bumplessly at the current pose
   with the flight's DOB setting ``dob`` active (deviation variables, zero state), stream
   setpoints for 0.3 s, switch to offboard and hover ``settle_s`` — as the daemon does: the DOB
   configured for the drop runs from offboard entry, so it has absorbed the hover's offset
   before the release (the hybrid DOB hovers as the standard one: d̂_l = 0 until the drop);
3. at a sample instant, before that sample's control step, send the release (``DO_GRIPPER``, as
   the daemon's default ``gripper`` method) and call :meth:`ControlLaw.begin_drop`, which keeps
   the observer state and loads d̂_l; d̂_l plays from that very sample, the labels' k = 0
   (Algorithm 1);
4. record ``record_s`` after the drop command.

Per mocap pose (100 Hz, with the SITL's noise and latency) the control law is stepped and the
setpoint sent, and the same MCAP topics the daemon writes are logged: ``/config``, ``/pose``,
``/setpoint``, ``/dob``, ``/telemetry`` (20 Hz), ``/event`` (``mode``, ``drop_command``,
``release_ack``, ...) and ``/drop_report``. ``t_s`` is the simulation clock (s) — the SITL's
monotonic clock. The messages are also kept in memory (:class:`DropFlight`), so labels can be
computed from the flight and from its log file and compared.

>>> f = fly_drop(DropFlightConfig(mass_kg=0.1, settle_s=1.0, record_s=1.0))  # doctest: +SKIP
>>> f.trace().mass_kg                                                          # doctest: +SKIP
0.1
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from companion.config import CompanionConfig, DobMode
from companion.control.design import DobDesign, design_for_mode
from companion.control.law import ControlLaw, Setpoint
from companion.predictor.labels import DropTrace, trace_from_messages
from sitl import mav
from sitl.config import PlantConfig
from sitl.vehicle import SimVehicle, quat_from_euler

__all__ = [
    "DropFlight",
    "DropFlightConfig",
    "fly_drop",
    "send_setpoint",
    "trace_from_messages",
]

_LOG = logging.getLogger(__name__)
_PX4_OFFBOARD = 6
_LANDED = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


@dataclass(frozen=True, slots=True)
class DropFlightConfig:
    """One simulated drop.

    mass_kg: payload, kg, in (0, payload capacity]. seed: plant RNG seed (mocap noise, release
    jitter). mode: DOB channel. dob: DOB during the drop (``none``/``standard``/``hybrid``;
    hybrid needs ``d_l``). hover_alt_m: m above ground. takeoff_s, settle_s: s. record_s: s
    recorded after the drop command. plant: SITL plant (payload and seed are set from this
    config). companion: daemon config (mode and DOB taken from here). design: DOB design
    (default: the daemon's built-in design for the mode and the autopilot's hover thrust).
    """

    mass_kg: float
    seed: int = 0
    mode: Literal["thrust", "position"] = "thrust"
    dob: DobMode = "standard"
    hover_alt_m: float = 1.0
    takeoff_s: float = 6.0
    settle_s: float = 12.0
    record_s: float = 8.2
    plant: PlantConfig | None = None
    companion: CompanionConfig | None = None
    design: DobDesign | None = None
    d_l: npt.NDArray[np.float64] | None = None
    method: str = "paper"


@dataclass(slots=True)
class DropFlight:
    """What a flight produced: messages per topic (as logged), times, the log path."""

    config: DropFlightConfig
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    t_drop_s: float = math.nan
    release_ack: int | None = None
    log_path: Path | None = None
    wall_time_s: float = 0.0
    vehicle_events: list[dict[str, Any]] = field(default_factory=list)
    design: DobDesign | None = None
    report: dict[str, Any] = field(default_factory=dict)

    def trace(self) -> DropTrace:
        """The in-memory :class:`DropTrace` (same content as read back from the log)."""
        return trace_from_messages(self.messages.get("/dob", []), self.messages.get("/event", []))


class _Recorder:
    """Keeps every message in memory and, if a path is given, writes the MCAP log."""

    def __init__(self, path: Path | None, config_snapshot: dict[str, Any]) -> None:
        self.messages: dict[str, list[dict[str, Any]]] = {}
        self._writer: Any = None
        if path is not None:
            from companion.flightlog import FlightLogWriter

            self._writer = FlightLogWriter(
                path,
                config_snapshot=config_snapshot,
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


def _telemetry(v: SimVehicle) -> dict[str, Any]:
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


def send_setpoint(v: SimVehicle, sp: Setpoint) -> None:
    """Hand one offboard setpoint to the in-process vehicle, as the daemon's MAVLink link does:
    ``SET_ATTITUDE_TARGET`` (thrust mode) or ``SET_POSITION_TARGET_LOCAL_NED`` (position)."""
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
            type_mask=0b0000_1111_1111_1000,  # position only (ignore vel, acc, yaw rate)
        )


def fly_drop(cfg: DropFlightConfig, *, log_path: Path | None = None) -> DropFlight:
    """Fly one drop (see the module docstring); write the MCAP log to ``log_path`` if given."""
    wall0 = time.monotonic()
    base_plant = cfg.plant or PlantConfig()
    plant = base_plant.model_copy(update={"payload_mass_kg": cfg.mass_kg, "seed": cfg.seed})
    plant = PlantConfig.model_validate(plant.model_dump())
    comp = cfg.companion or CompanionConfig()
    comp = comp.model_copy(
        update={"control": comp.control.model_copy(update={"mode": cfg.mode, "dob": cfg.dob})}
    )
    v = SimVehicle(plant, autopilot="px4")
    hover = float(v.params.get("MPC_THR_HOVER"))
    design = cfg.design or design_for_mode(
        cfg.mode,
        hover_thrust=hover,
        dt_s=comp.control.sample_time_s,
        motor_lag_s=comp.control.motor_lag_s,
        q_cutoff_hz=comp.control.thrust_q_cutoff_hz,
    )
    law = ControlLaw(comp.law_config(), design, hover_thrust=hover)
    snapshot = {
        "source": "companion.simflight",
        "companion": comp.model_dump(mode="json"),
        "plant": plant.model_dump(mode="json"),
        "design": design.to_json(),
        "mass_kg": cfg.mass_kg,
        "seed": cfg.seed,
        "dob": cfg.dob,
    }
    rec = _Recorder(log_path, snapshot)
    flight = DropFlight(config=cfg, log_path=log_path, design=design)
    dt = comp.control.sample_time_s
    try:
        rec.write(
            "/event",
            0.0,
            {
                "kind": "start",
                "autopilot": "px4",
                "hover_thrust": hover,
                "hover_thrust_source": "param",
                "design": design.to_json(),
            },
        )
        if v.handle_command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]) != 0:
            raise RuntimeError("SITL refused to arm")
        nan = math.nan
        takeoff = [nan, 0, 0, nan, nan, nan, cfg.hover_alt_m]
        if v.handle_command_long(mav.MAV_CMD_NAV_TAKEOFF, takeoff) != 0:
            raise RuntimeError("SITL refused the take-off")
        controlling = False
        offboard_at = math.inf
        drop_at = math.inf
        end_at = math.inf
        n_tel = 0
        t_engage = cfg.takeoff_s
        while True:
            v.step(dt)
            t = v.time_s
            if t >= n_tel * 0.05:
                rec.write("/telemetry", t, _telemetry(v))
                n_tel += 1
            for cmd, result in v.pop_command_acks():
                if cmd == mav.MAV_CMD_DO_GRIPPER:
                    flight.release_ack = result
                    rec.write(
                        "/event",
                        t,
                        {
                            "kind": "release_ack",
                            "result": result,
                            "ack": {"command": cmd, "result": result},
                        },
                    )
            if t >= drop_at:
                # Algorithm 1: the release is commanded at sample k0 and d̂_l plays from that
                # very sample — the one the labels index as k = 0 (the first DOB sample at or
                # after the drop_command event), as the daemon does in its control loop.
                drop_at = math.inf
                r = v.handle_command_long(mav.MAV_CMD_DO_GRIPPER, [1, 0, 0, 0, 0, 0, 0])
                law.begin_drop(cfg.d_l, cfg.dob, t)
                flight.t_drop_s = t
                rec.write(
                    "/event",
                    t,
                    {
                        "kind": "drop_command",
                        "mass_kg": cfg.mass_kg,
                        "dob": cfg.dob,
                        "method": cfg.method,
                        "release": "gripper",
                        "d_l_samples": 0 if cfg.d_l is None else int(np.size(cfg.d_l)),
                        "immediate_result": r,
                    },
                )
                end_at = t + cfg.record_s
            poses = v.mocap_poses()
            if not controlling and t >= t_engage and poses:
                p = poses[-1]
                law.set_dob(cfg.dob)  # the drop's DOB hovers too (engage starts it at 0)
                law.set_reference(z_ref_m=cfg.hover_alt_m, x_m=p.x_m, y_m=p.y_m, yaw_deg=0.0)
                # Bumpless as the daemon: C starts from the thrust the autopilot commands
                # (PX4's ATTITUDE_TARGET), which carries the payload's weight.
                thrust0 = v.state().thrust_norm if cfg.mode == "thrust" else hover
                law.engage(z_m=p.z_m, xy_m=(p.x_m, p.y_m), thrust_norm=thrust0)
                controlling = True
                offboard_at = t + 0.3
            for p in poses:
                if controlling:
                    out = law.step(p.z_m, (p.x_m, p.y_m), t, seq=p.seq)
                    send_setpoint(v, out.setpoint)
                    rec.write("/setpoint", t, out.setpoint.to_log())
                    rec.write("/dob", t, out.dob.to_log())
                rec.write("/pose", t, p.to_log())
                v.receive_vision_pose(x_ned_m=p.x_m, y_ned_m=-p.y_m, z_ned_m=-p.z_m)
            if t >= offboard_at:
                offboard_at = math.inf
                r = v.handle_command_long(
                    mav.MAV_CMD_DO_SET_MODE, [1, _PX4_OFFBOARD, 0, 0, 0, 0, 0]
                )
                if r != 0:
                    raise RuntimeError(f"SITL refused offboard (MAV_RESULT {r})")
                rec.write(
                    "/event", t, {"kind": "mode", "action": "offboard", "z_ref_m": cfg.hover_alt_m}
                )
                drop_at = t + cfg.settle_s
            if t >= end_at - 1e-9:
                break
        window = law.drop_window()
        from companion.metrics import compute_drop_metrics

        met = compute_drop_metrics(
            window.t_s,
            window.z_m,
            window.z_ref_m,
            flight.t_drop_s,
            comp.payload.window_s,
            1.0 / dt,
        )
        flight.report = {
            "accepted": True,
            "completed": True,
            "code": "ok",
            "error": None,
            "mass_kg": cfg.mass_kg,
            "dob": cfg.dob,
            "method": cfg.method,
            "l2_m": met.l2_m,
            "max_dev_m": met.max_dev_m,
            "ss_err_m": met.ss_err_m,
            "log": None if log_path is None else str(log_path),
        }
        rec.write("/drop_report", v.time_s, flight.report)
    finally:
        rec.close()
    flight.messages = rec.messages
    flight.vehicle_events = list(v.events)
    flight.wall_time_s = time.monotonic() - wall0
    _LOG.debug(
        "drop %.3f kg (seed %d) flown in %.2f s wall", cfg.mass_kg, cfg.seed, flight.wall_time_s
    )
    return flight
