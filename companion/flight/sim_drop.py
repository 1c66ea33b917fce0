"""In-process drop flight: SimVehicle + the daemon's ControlLaw at 100 Hz, faster than real time.

One call to :func:`fly_drop` does what the daemon does on a real drone, with the SITL vehicle
(``sitl.vehicle.SimVehicle``) stepped in the same process instead of MAVLink and zenoh:

1. arm, NAV_TAKEOFF to ``hover_alt_m`` (PX4 hold), wait ``takeoff_s``;
2. engage the :class:`~companion.control.law.ControlLaw` bumplessly at the current pose
   with the flight's DOB setting ``dob`` active (deviation variables, zero state), stream
   setpoints for 0.3 s, switch to offboard and hover ``settle_s``, through the same flight
   sequencer as the daemon: the DOB
   configured for the drop runs from offboard entry, so it has absorbed the hover's offset
   before the release (the hybrid DOB hovers as the standard one: d̂_l = 0 until the drop);
3. at a sample instant, before that sample's control step, send the release (``DO_GRIPPER``, as
   the daemon's default ``gripper`` method) and call :meth:`ControlLaw.begin_drop`, which keeps
   the observer state and loads d̂_l; d̂_l plays from that very sample, the labels' k = 0
   (Algorithm 1);
4. record ``record_s`` after the drop command; the release is supervised as in the daemon
   (:class:`~companion.flight.release_check.ReleaseSupervisor`): a refused ack, no ack within
   ``payload.release.ack_timeout_s`` or a ``release_unconfirmed`` physics check stops d̂_l at
   once, and the report carries the ``release_check`` and the payload state it implies.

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
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.config import CompanionConfig
from companion.control.design import DobDesign, design_for_mode
from companion.control.law import ControlLaw
from companion.flight.release_check import ReleaseSupervisor
from companion.flight.sequencer import Phase
from companion.flight.sim import SimFlight, SimRecorder
from companion.flight.vehicle import Frame
from companion.flightlog.trace import DropTrace, trace_from_messages
from companion.metrics import compute_drop_metrics
from companion.wire.mission import ActuationMode, DobSetting
from sitl import mav
from sitl.config import PlantConfig
from sitl.vehicle import SimVehicle

__all__ = ["DropFlight", "DropFlightConfig", "fly_drop"]

_LOG = logging.getLogger(__name__)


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
    mode: ActuationMode = ActuationMode.THRUST
    dob: DobSetting = DobSetting.STANDARD
    hover_alt_m: float = 1.0
    takeoff_s: float = 6.0
    settle_s: float = 12.0
    record_s: float = 8.2
    plant: PlantConfig | None = None
    companion: CompanionConfig | None = None
    design: DobDesign | None = None
    d_l: npt.NDArray[np.float64] | None = None
    method: str = "paper"
    #: The payload actually on the plant, kg (``None``: ``mass_kg``; 0: none hooked) — a
    #: request that does not match what the vehicle carries.
    plant_payload_kg: float | None = None
    #: Autopilot parameters set before the flight, e.g. ``{"PD_GRIPPER_TYPE": -1}`` (no
    #: gripper: DO_GRIPPER is refused).
    params: dict[str, float] = field(default_factory=dict)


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
    #: The release's verdict (ack, physics check, payload state after).
    supervisor: ReleaseSupervisor | None = None

    def trace(self) -> DropTrace:
        """The in-memory :class:`DropTrace` (same content as read back from the log)."""
        return trace_from_messages(self.messages.get("/dob", []), self.messages.get("/event", []))


def fly_drop(cfg: DropFlightConfig, *, log_path: Path | None = None) -> DropFlight:
    """Fly one drop (see the module docstring); write the MCAP log to ``log_path`` if given."""
    wall0 = time.monotonic()
    base_plant = cfg.plant or PlantConfig()
    on_plant = cfg.mass_kg if cfg.plant_payload_kg is None else cfg.plant_payload_kg
    plant = base_plant.model_copy(update={"payload_mass_kg": on_plant, "seed": cfg.seed})
    plant = PlantConfig.model_validate(plant.model_dump())
    comp = cfg.companion or CompanionConfig()
    comp = comp.model_copy(
        update={
            "control": comp.control.model_copy(
                update={"mode": ActuationMode(cfg.mode), "dob": DobSetting(cfg.dob)}
            )
        }
    )
    v = SimVehicle(plant, autopilot="px4")
    for name, value in cfg.params.items():
        v.params.set(name, float(value))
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
        "source": "companion.flight.sim_drop",
        "companion": comp.model_dump(mode="json"),
        "plant": plant.model_dump(mode="json"),
        "design": design.to_json(),
        "mass_kg": cfg.mass_kg,
        "seed": cfg.seed,
        "dob": cfg.dob,
    }
    rec = SimRecorder(log_path, snapshot)
    flight = DropFlight(config=cfg, log_path=log_path, design=design)
    end_at = math.inf
    supervisor: ReleaseSupervisor | None = None
    ack_deadline_s = math.inf

    def on_ack(result: int) -> None:
        if supervisor is not None and supervisor.ack_result is None:
            supervisor.on_ack(result, t_s=v.time_s)

    def until(t_s: float) -> bool:
        if supervisor is not None:
            if supervisor.ack_result is None and t_s >= ack_deadline_s:
                supervisor.on_ack(None, t_s=t_s)
            if supervisor.check is None and supervisor.poll() is not None:
                rec.write("/event", t_s, {"kind": "release_check", **supervisor.to_json()})
        return t_s >= end_at - 1e-9

    def on_phase(phase: Phase, t_s: float) -> None:
        if phase is Phase.SWITCHING:
            event = {"kind": "mode", "action": "offboard", "z_ref_m": cfg.hover_alt_m}
            rec.write("/event", t_s, event)
            sim.at(t_s + cfg.settle_s, release)

    def engage(t_s: float, frames: list[Frame]) -> bool:
        if not frames:
            return False
        # The drop's DOB hovers too (engage starts it at zero state).
        sim.sequencer.engage(z_ref_m=cfg.hover_alt_m, pose=frames[-1].pose, t_s=t_s, dob=cfg.dob)
        return True

    def release(t_s: float, frames: list[Frame]) -> bool:
        sim.sequencer.arm_release(d_l=cfg.d_l, dob=cfg.dob, on_release=released)
        return True

    def released(t_s: float) -> None:
        nonlocal end_at, supervisor, ack_deadline_s
        flight.t_drop_s = t_s
        supervisor = ReleaseSupervisor(law=law, config=comp, mass_kg=cfg.mass_kg, t0_s=t_s)
        ack_deadline_s = t_s + comp.payload.release.ack_timeout_s
        immediate = sim.vehicle.release_result
        if immediate is not None and immediate != mav.MAV_RESULT_IN_PROGRESS:
            supervisor.on_ack(
                immediate, t_s=t_s
            )  # answered at once (refused, or already satisfied)
        rec.write(
            "/event",
            t_s,
            {
                "kind": "drop_command",
                "mass_kg": cfg.mass_kg,
                "dob": cfg.dob,
                "method": cfg.method,
                "release": "gripper",
                "d_l_samples": 0 if cfg.d_l is None else int(np.size(cfg.d_l)),
                "immediate_result": sim.vehicle.release_result,
            },
        )
        end_at = t_s + cfg.record_s

    sim = SimFlight(vehicle=v, law=law, recorder=rec, on_phase=on_phase, on_release_ack=on_ack)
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
        sim.take_off(cfg.hover_alt_m)
        sim.at(cfg.takeoff_s, engage)
        sim.run(
            until,
            max_t_s=cfg.takeoff_s + cfg.settle_s + cfg.record_s + 60.0,
            what="drop flight",
        )
        flight.release_ack = sim.release_ack
        window = law.drop_window()
        met = compute_drop_metrics(
            window.t_s,
            window.z_m,
            window.z_ref_m,
            flight.t_drop_s,
            comp.payload.window_s,
            1.0 / law.dt_s,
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
        if supervisor is not None:
            flight.supervisor = supervisor
            check = supervisor.check
            flight.report.update(
                release_check=None if check is None else check.outcome.value,
                release=supervisor.to_json(),
            )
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
