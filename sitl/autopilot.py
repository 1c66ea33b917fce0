"""Autopilot core shared by the PX4 and ArduPilot flavours.

The core owns what both flavours do the same way: arming state, land detection (plant contact
held for a trigger time), the behaviours a mode maps to, the position controller, offboard/guided
setpoint bookkeeping and timeouts, the hover-thrust estimator, release bookkeeping, events and
command acknowledgements. A flavour (:mod:`sitl.px4`, :mod:`sitl.ardupilot`) maps MAVLink
commands and modes onto it and supplies gains from its parameter store.

Behaviours (``Behaviour``): ``IDLE`` (disarmed or landed without climb intent: zero thrust,
integrators reset), ``HOLD`` (position hold at ``hold_sp``), ``TAKEOFF`` (vertical reference
ramped to the target altitude, then ``HOLD`` there), ``LAND`` (descend at the land speed, hold
xy), ``OFFBOARD`` (external attitude/thrust or position setpoints), ``LEVEL_HOVER`` (level
attitude, altitude held: ArduPilot's GUIDED timeout).

Opt-in parts (plant config): with ``estimator = "height_filter"`` the controller, the hold and
take-off references and the hover-thrust estimator see :class:`sitl.estimator.HeightEstimator`'s
height, vertical velocity and acceleration instead of the plant's; with
``autopilot_chain = "px4"`` the chain follows PX4 v1.16 more closely: the hover-thrust estimate
is used (MPC_USE_HTE = 1) and each change of it is handed over to the vertical integrator so the
thrust does not jump (PositionControl::updateHoverThrust), and the D term uses the derivative of
the velocity estimate low-passed at MPC_VELD_LP. With the rigid-body plant the attitude and rate
loops (:mod:`sitl.attitude_control`) take their gains from the MC_* parameters.

Times are the simulation clock in seconds.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from typing import Any

from companion.wire.frames import euler_from_quat
from sitl import mav
from sitl.attitude_control import RateGains
from sitl.estimator import HeightEstimator
from sitl.hover_thrust import HoverThrustEstimator
from sitl.params import ParamStore
from sitl.plant import QuadPlant
from sitl.position_control import NAN, PositionController, PositionGains, Vec3

__all__ = ["AutopilotCore", "Behaviour", "SetpointKind"]

_NAN3: Vec3 = (NAN, NAN, NAN)
_STREAM_MAX_AGE_S = 0.5  # PX4: offboard needs setpoints at > 2 Hz


class Behaviour(enum.Enum):
    """What the controller does this tick, independent of the flavour's mode numbering."""

    IDLE = "idle"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    OFFBOARD = "offboard"
    LEVEL_HOVER = "level_hover"


class SetpointKind(enum.Enum):
    """Which external setpoint was streamed last."""

    NONE = "none"
    ATTITUDE = "attitude"
    POSITION = "position"


class AutopilotCore:
    """Flavour-independent autopilot state machine and control loop."""

    flavour = "core"

    def __init__(self, plant: QuadPlant, params: ParamStore, *, events: list[dict[str, Any]],
                 use_hover_estimator: bool) -> None:
        self.plant = plant
        self.params = params
        self.events = events
        self.use_hover_estimator = use_hover_estimator
        self.dt_s = 1.0 / plant.cfg.position_control_rate_hz
        self.armed = False
        self.armed_at_s = 0.0
        self.landed = True
        self._contact_since_s: float | None = 0.0
        self.behaviour = Behaviour.HOLD
        self.mode = ""
        self.hold_sp: Vec3 = (0.0, 0.0, 0.0)
        self.yaw_sp = 0.0
        self.takeoff_target_z = 0.0
        self.takeoff_ref_z = 0.0
        self.takeoff_ref_v = 0.0
        self.takeoff_started_s: float | None = None
        self.sp_kind = SetpointKind.NONE
        self.sp_time_s = -math.inf
        self.att_sp = (0.0, 0.0, 0.0, 0.0)  # roll, pitch, yaw (rad), thrust (0..1 or raw)
        self.att_sp_ignore_thrust = False
        self.pos_sp: Vec3 = _NAN3
        self.vel_sp: Vec3 = _NAN3
        self.acc_sp: Vec3 = _NAN3
        self.pos_sp_yaw = NAN
        self.thrust_out = 0.0
        self.pending_acks: list[tuple[float, int, int]] = []  # (due time, command, result)
        self.acks: list[tuple[int, int]] = []
        self.controller = PositionController(self.gains())
        self._param_version = params.version
        self.hte = HoverThrustEstimator(hover_init=self.hover_param())
        self._released_reported = False
        cfg = plant.cfg
        self.estimator = HeightEstimator(cfg) if cfg.estimator == "height_filter" else None
        self.px4_chain = cfg.autopilot_chain == "px4"
        if self.px4_chain:
            self.hte.px4_v116 = True
        self._hover_prev: float | None = None
        self._vel_prev: Vec3 | None = None
        self._acc_lp: list[float] = [0.0, 0.0, 0.0]
        if plant.rigid:
            plant.inner.set_gains(self.rate_gains())

    # ----------------------------------------------------------------- flavour hooks
    def gains(self) -> PositionGains:
        """Controller gains from the parameter store."""
        raise NotImplementedError

    def hover_param(self) -> float:
        """The hover-thrust parameter (MPC_THR_HOVER / MOT_THST_HOVER), normalised."""
        raise NotImplementedError

    def land_speed_m_s(self) -> float:
        """Final descent speed, m/s."""
        raise NotImplementedError

    def takeoff_speed_m_s(self) -> float:
        """Climb speed of the takeoff ramp, m/s."""
        raise NotImplementedError

    def on_landed_disarm(self) -> None:
        """Mode to fall back to after auto-disarm on landing."""

    def flavour_tick(self, now_s: float) -> None:
        """Flavour-specific periodic checks (offboard loss, hover learning, auto-disarm)."""

    def rate_gains(self) -> RateGains:
        """Attitude/rate controller gains (rigid-body plant); PX4 defaults unless a flavour
        maps its own parameters."""
        return RateGains.px4_default()

    def attitude_setpoint_output(self) -> tuple[float, float, float, float]:
        """Attitude (rad) and thrust (0..1) for an ATTITUDE setpoint in OFFBOARD."""
        self.controller.reset()
        roll, pitch, yaw, thrust = self.att_sp
        return roll, pitch, yaw, thrust

    # ----------------------------------------------------------------- helpers
    @property
    def now_s(self) -> float:
        return self.plant.time_s

    def event(self, kind: str, **fields: Any) -> None:
        """Append an event dict ``{"time_s", "kind", ...}``."""
        self.events.append({"time_s": round(self.now_s, 6), "kind": kind, **fields})

    def nav_position(self) -> Vec3:
        """Position the autopilot believes (NED, m): the plant's, or with the estimator its
        height."""
        p = self.plant
        if self.estimator is None:
            return (p.x_m, p.y_m, p.z_m)
        return (p.x_m, p.y_m, self.estimator.z_m)

    def nav_velocity(self) -> Vec3:
        """Velocity the autopilot believes (NED, m/s)."""
        p = self.plant
        if self.estimator is None:
            return (p.vx_m_s, p.vy_m_s, p.vz_m_s)
        return (p.vx_m_s, p.vy_m_s, self.estimator.vz_out_m_s)

    def hover_thrust(self) -> float:
        """Hover thrust the controller uses (parameter, or the estimate when enabled)."""
        if self.use_hover_estimator and self.hte.valid:
            return self.hte.output()
        return self.hover_param()

    def set_mode(self, mode: str, behaviour: Behaviour) -> None:
        """Switch mode name and behaviour, logging a ``mode`` event on change."""
        if behaviour in (Behaviour.HOLD, Behaviour.LEVEL_HOVER) and self.behaviour != behaviour:
            p = self.plant
            self.hold_sp = self.nav_position()
            self.yaw_sp = p.yaw_rad
        if behaviour == Behaviour.TAKEOFF:
            self.takeoff_started_s = None
        changed = mode != self.mode
        self.mode = mode
        self.behaviour = behaviour
        if changed:
            self.event("mode", mode=mode)

    def arm(self) -> None:
        """Arm (caller checked preconditions)."""
        if not self.armed:
            self.armed = True
            self.armed_at_s = self.now_s
            self.controller.reset()
            self.event("armed")

    def disarm(self, reason: str) -> None:
        """Disarm; motors stop."""
        if self.armed:
            self.armed = False
            self.event("disarmed", reason=reason)

    def streaming(self) -> bool:
        """External setpoints arrive at > 2 Hz (last one younger than 0.5 s)."""
        return self.now_s - self.sp_time_s <= _STREAM_MAX_AGE_S

    def start_takeoff(self, alt_m: float) -> None:
        """Begin (or re-target) a takeoff to ``alt_m`` above home."""
        p = self.plant
        x, y, z = self.nav_position()
        self.takeoff_target_z = -alt_m
        self.takeoff_ref_z = z
        self.takeoff_ref_v = 0.0
        self.takeoff_started_s = None
        self.hold_sp = (x, y, -alt_m)
        self.yaw_sp = p.yaw_rad

    def schedule_release(self, source: str) -> None:
        """Open the hook (plant applies delay and jitter)."""
        at = self.plant.schedule_release()
        self.event("release_command", source=source,
                   release_at_s=None if at is None else round(at, 6),
                   payload_attached=self.plant.payload_attached)

    # ----------------------------------------------------------------- control tick
    def tick(self) -> None:
        """One autopilot cycle at ``position_control_rate_hz``."""
        now = self.now_s
        p = self.plant
        if self.params.version != self._param_version:
            self._param_version = self.params.version
            self.controller.gains = self.gains()
            if p.rigid:
                p.inner.set_gains(self.rate_gains())
        if self.estimator is not None:
            self.estimator.update(time_s=now, z_true_m=p.z_m, az_true_m_s2=p.az_m_s2,
                                  dt_s=self.dt_s, vz_true_m_s=p.vz_m_s)
        self._land_detector(now)
        self.flavour_tick(now)
        for due, cmd, res in list(self.pending_acks):
            if due <= now + 1e-9:
                self.acks.append((cmd, res))
                self.pending_acks.remove((due, cmd, res))
        if p.released_at_s is not None and not self._released_reported:
            self._released_reported = True
            self.event("payload_released", released_at_s=round(p.released_at_s, 6),
                       mass_kg=p.mass_kg,
                       position_ned_m=[round(p.x_m, 4), round(p.y_m, 4), round(p.z_m, 4)])
        roll, pitch, yaw, thrust = self._control(now)
        self.thrust_out = thrust
        p.set_command(thrust_norm=thrust, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw)

    def _land_detector(self, now: float) -> None:
        p = self.plant
        trig = self._land_trigger_time_s()
        if p.in_contact:
            if self._contact_since_s is None:
                self._contact_since_s = now
            if not self.landed and now - self._contact_since_s >= trig:
                self.landed = True
                self.event("landed", x_m=round(p.x_m, 4), y_m=round(p.y_m, 4))
        else:
            self._contact_since_s = None
            if self.landed:
                self.landed = False
                self.event("in_air")

    def _land_trigger_time_s(self) -> float:
        return 1.0

    def _control(self, now: float) -> tuple[float, float, float, float]:
        p = self.plant
        b = self.behaviour
        if not self.armed or (self.landed and b not in (Behaviour.TAKEOFF, Behaviour.OFFBOARD)):
            self.controller.reset()
            if self.landed and b in (Behaviour.HOLD, Behaviour.LEVEL_HOVER):
                self.hold_sp = self.nav_position()
            return 0.0, 0.0, p.yaw_rad, 0.0
        pos_sp, vel_ff, acc_ff = self.hold_sp, (0.0, 0.0, 0.0), _NAN3
        yaw_sp = self.yaw_sp
        if b == Behaviour.TAKEOFF:
            out = self._takeoff_reference(now)
            if out is None:
                self.controller.reset()
                return 0.0, 0.0, p.yaw_rad, 0.0
            pos_sp, vel_ff = out
        elif b == Behaviour.LAND:
            pos_sp = (self.hold_sp[0], self.hold_sp[1], NAN)
            vel_ff = (0.0, 0.0, self.land_speed_m_s())
        elif b == Behaviour.LEVEL_HOVER:
            pos_sp = (NAN, NAN, self.hold_sp[2])
            vel_ff, acc_ff = (NAN, NAN, 0.0), (0.0, 0.0, NAN)
        elif b == Behaviour.OFFBOARD:
            if self.sp_kind == SetpointKind.ATTITUDE:
                return self.attitude_setpoint_output()
            if self.sp_kind == SetpointKind.POSITION:
                pos_sp, vel_ff, acc_ff = self.pos_sp, self.vel_sp, self.acc_sp
                if math.isfinite(self.pos_sp_yaw):
                    self.yaw_sp = yaw_sp = self.pos_sp_yaw
        hover = self.hover_thrust()
        if self.estimator is None and not self.px4_chain:
            pos = (p.x_m, p.y_m, p.z_m)
            vel = (p.vx_m_s, p.vy_m_s, p.vz_m_s)
            acc = (p.ax_m_s2, p.ay_m_s2, p.az_m_s2)
            acc_up = -p.az_m_s2
        else:
            pos, vel = self.nav_position(), self.nav_velocity()
            acc = self._velocity_derivative(vel) if self.px4_chain else (
                p.ax_m_s2, p.ay_m_s2, p.az_m_s2)
            acc_up = -(self.estimator.az_m_s2 if self.estimator is not None else p.az_m_s2)
        if self.px4_chain:
            if self._hover_prev is not None and hover != self._hover_prev:
                self.controller.handover_hover_thrust(self._hover_prev, hover)
            self._hover_prev = hover
        out_c = self.controller.update(pos=pos, vel=vel, acc=acc, pos_sp=pos_sp, vel_ff=vel_ff,
                                       acc_ff=acc_ff, yaw_sp=yaw_sp, hover_thrust=hover,
                                       dt_s=self.dt_s)
        if not self.landed and not p.in_contact:
            self.hte.update(acc_up_m_s2=acc_up, thrust_up_norm=-self.controller.thr_sp[2],
                            dt_s=self.dt_s)
        return out_c.roll_rad, out_c.pitch_rad, out_c.yaw_rad, out_c.thrust_norm

    def _velocity_derivative(self, vel: Vec3) -> Vec3:
        """PX4: the D term's acceleration is the velocity's difference low-passed at
        MPC_VELD_LP (first order here)."""
        prev = self._vel_prev
        self._vel_prev = vel
        if prev is None:
            return (0.0, 0.0, 0.0)
        cutoff = self.params.get("MPC_VELD_LP") if "MPC_VELD_LP" in self.params else 5.0
        a = 1.0 if cutoff <= 0.0 else 1.0 - math.exp(-2.0 * math.pi * cutoff * self.dt_s)
        lp = self._acc_lp
        for i in range(3):
            lp[i] += ((vel[i] - prev[i]) / self.dt_s - lp[i]) * a
        return (lp[0], lp[1], lp[2])

    def _takeoff_reference(self, now: float) -> tuple[Vec3, Vec3] | None:
        """Ramped vertical reference; ``None`` while the motors spool up."""
        if self.takeoff_started_s is None:
            self.takeoff_started_s = max(now, self.armed_at_s)
            self.takeoff_ref_z = min(self.nav_position()[2], 0.0)
        elapsed = now - self.takeoff_started_s
        spool = self._spoolup_time_s() if self.landed else 0.0
        if elapsed < spool:
            return None
        speed = self.takeoff_speed_m_s()
        ramp_t = self._takeoff_ramp_time_s()
        v = speed if ramp_t <= 0.0 else min(speed, speed * (elapsed - spool) / ramp_t)
        remaining = self.takeoff_ref_z - self.takeoff_target_z
        v = min(v, math.sqrt(2.0 * 1.0 * max(remaining, 0.0)))
        self.takeoff_ref_v = v
        self.takeoff_ref_z = max(self.takeoff_ref_z - v * self.dt_s, self.takeoff_target_z)
        if remaining <= 1e-3:
            self.on_takeoff_complete()
            return (self.hold_sp, (0.0, 0.0, 0.0))
        return ((self.hold_sp[0], self.hold_sp[1], self.takeoff_ref_z), (0.0, 0.0, -v))

    def _spoolup_time_s(self) -> float:
        return 1.0

    def _takeoff_ramp_time_s(self) -> float:
        return 3.0

    def on_takeoff_complete(self) -> None:
        """Called when the takeoff reference has reached the target."""
        self.event("takeoff_complete", alt_m=round(-self.plant.z_m, 4))

    # ----------------------------------------------------------------- external setpoints
    def set_attitude_target(self, q_wxyz: tuple[float, float, float, float], thrust: float,
                            type_mask: int) -> bool:
        """Store a SET_ATTITUDE_TARGET; return ``False`` if it is unusable (ignored)."""
        roll, pitch, yaw, old_thrust = self.att_sp
        if not type_mask & 128:  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            w, x, y, z = q_wxyz
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not math.isfinite(n) or n < 1e-6:
                return False
            roll, pitch, yaw = euler_from_quat(w / n, x / n, y / n, z / n)
        if not type_mask & 64:  # THROTTLE_IGNORE
            if not math.isfinite(thrust):
                return False
            old_thrust = min(max(thrust, 0.0), 1.0)
        self.att_sp = (roll, pitch, yaw, old_thrust)
        self.sp_kind = SetpointKind.ATTITUDE
        self.sp_time_s = self.now_s
        return True

    def set_position_target(self, pos: Vec3, vel: Vec3, acc: Vec3, yaw_rad: float,
                            type_mask: int) -> bool:
        """Store a SET_POSITION_TARGET_LOCAL_NED honouring ``type_mask`` (NaN = ignored)."""
        def pick(v: Vec3, bit0: int) -> Vec3:
            return (v[0] if not type_mask & bit0 else NAN,
                    v[1] if not type_mask & (bit0 << 1) else NAN,
                    v[2] if not type_mask & (bit0 << 2) else NAN)

        p, v, a = pick(pos, 1), pick(vel, 8), pick(acc, 64)
        if not any(math.isfinite(c) for c in (*p, *v, *a)):
            return False
        self.pos_sp, self.vel_sp, self.acc_sp = p, v, a
        self.pos_sp_yaw = yaw_rad if not type_mask & 1024 else NAN
        self.sp_kind = SetpointKind.POSITION
        self.sp_time_s = self.now_s
        return True

    # ---------------------------------------------------------------- commands
    def _command_handlers(self) -> dict[int, Callable[[list[float]], int]]:
        """COMMAND_LONG handlers: command id → handler of the 7 params (NaN where not sent)
        returning a MAV_RESULT. These five every flavour answers; a flavour adds its own
        release actuator command."""
        return {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mav.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: self._cmd_land,
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_DO_GRIPPER: self._cmd_gripper,
        }

    def _cmd_arm(self, prm: list[float]) -> int:
        """COMPONENT_ARM_DISARM, with the flavour's arming rules."""
        raise NotImplementedError

    def _cmd_takeoff(self, prm: list[float]) -> int:
        """NAV_TAKEOFF, with the flavour's altitude convention and preconditions."""
        raise NotImplementedError

    def _cmd_set_mode(self, prm: list[float]) -> int:
        """DO_SET_MODE with the flavour's custom mode numbers."""
        raise NotImplementedError

    def _cmd_gripper(self, prm: list[float]) -> int:
        """DO_GRIPPER (release or grab), with the flavour's gripper semantics."""
        raise NotImplementedError

    def handle_command(self, command: int, params: Sequence[float]) -> int:
        """Dispatch one COMMAND_LONG; returns MAV_RESULT (``UNSUPPORTED`` for an unknown one)."""
        prm = [float(v) for v in params] + [math.nan] * (7 - len(params))
        handler = self._command_handlers().get(command)
        if handler is None:
            return mav.MAV_RESULT_UNSUPPORTED
        return handler(prm)

    def _cmd_land(self, prm: list[float]) -> int:
        """NAV_LAND (and a switch to the land mode): descend where the vehicle is."""
        del prm
        if self.behaviour != Behaviour.LAND:
            self.hold_sp = self.nav_position()
        self.set_mode("land", Behaviour.LAND)
        return mav.MAV_RESULT_ACCEPTED

    def pop_acks(self) -> list[tuple[int, int]]:
        """Final acknowledgements of long-running commands since the last call."""
        out, self.acks = self.acks, []
        return out
