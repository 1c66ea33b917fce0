"""ArduCopter flavour: GUIDED, GUID_OPTIONS thrust semantics, GUID_TIMEOUT, servo release.

Copter mode numbers (heartbeat ``custom_mode``): 0 stabilize, 2 alt_hold, 4 guided, 5 loiter,
9 land. Boots in stabilize. Without RC, stabilize is only allowed on the ground, alt_hold acts as
a level hover at the current altitude, loiter holds position. RTL (6) and the rest are FAILED.

GUIDED: position/velocity targets are tracked by the shared cascade (with ArduPilot's PSC_*
gains; the PSC_ACCZ PID's integral action is lumped into PSC_VELZ_I — an approximation).
SET_ATTITUDE_TARGET: with GUID_OPTIONS bit 3 (value 8) the thrust field is the collective
thrust; otherwise it is a climb-rate demand (0.5 = hold, 1 = WPNAV_SPEED_UP, 0 =
WPNAV_SPEED_DN). No attitude target for GUID_TIMEOUT seconds → level hover (altitude held).
MOT_THST_HOVER is learned in flight (MOT_HOVER_LEARN ≥ 1, 10 s time constant, level and
steady only). Arming refusals and bad modes return FAILED (4), as ArduPilot does, and so does
DO_SET_SERVO on an output whose SERVOn_FUNCTION is in use (a motor, ...).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl import mav
from sitl.autopilot import AutopilotCore, Behaviour, SetpointKind
from sitl.params import ParamStore
from sitl.plant import QuadPlant
from sitl.position_control import NAN, PositionGains, Vec3

__all__ = ["ARDUPILOT_MODES", "ArduPilotAutopilot"]

ARDUPILOT_MODES: dict[int, str] = {0: "stabilize", 2: "alt_hold", 4: "guided", 5: "loiter",
                                   9: "land"}
_MODE_NUMBER = {v: k for k, v in ARDUPILOT_MODES.items()}
_BEHAVIOUR = {"stabilize": Behaviour.HOLD, "alt_hold": Behaviour.LEVEL_HOVER,
              "guided": Behaviour.HOLD, "loiter": Behaviour.HOLD, "land": Behaviour.LAND}
_HOVER_LEARN_TC_S = 10.0
#: SERVOn_FUNCTION values DO_SET_SERVO may drive (ArduPilot's AP_ServoRelayEvents): disabled,
#: RC pass-through, sprayer pump / spinner, gripper, RCIN1..RCIN16.
_SET_SERVO_FUNCTIONS = frozenset({0, 1, 22, 23, 28, *range(51, 67)})
_FORCE_MAGIC = 2989.0


class ArduPilotAutopilot(AutopilotCore):
    """ArduCopter 4.x emulation on the shared core."""

    flavour = "ardupilot"

    def __init__(self, plant: QuadPlant, *, events: list[dict[str, Any]],
                 use_hover_estimator: bool = False) -> None:
        super().__init__(plant, ParamStore.ardupilot(), events=events,
                         use_hover_estimator=False)
        del use_hover_estimator  # ArduPilot learns MOT_THST_HOVER instead
        self.flew_since_arm = False
        self.set_mode("stabilize", Behaviour.HOLD)

    def gains(self) -> PositionGains:
        g = self.params.get
        return PositionGains(
            pos_p_xy=g("PSC_POSXY_P"), pos_p_z=g("PSC_POSZ_P"), vel_p_xy=g("PSC_VELXY_P"),
            vel_i_xy=g("PSC_VELXY_I"), vel_d_xy=g("PSC_VELXY_D"), vel_p_z=g("PSC_VELZ_P"),
            vel_i_z=g("PSC_VELZ_I"), vel_d_z=0.0, thr_min=0.1, thr_max=1.0, thr_xy_margin=0.3,
            tilt_max_rad=math.radians(g("ANGLE_MAX") / 100.0), vel_max_xy=12.0,
            vel_max_up=g("WPNAV_SPEED_UP") / 100.0, vel_max_dn=g("WPNAV_SPEED_DN") / 100.0,
        )

    def hover_param(self) -> float:
        return self.params.get("MOT_THST_HOVER")

    def land_speed_m_s(self) -> float:
        return self.params.get("LAND_SPEED") / 100.0

    def takeoff_speed_m_s(self) -> float:
        return self.params.get("WPNAV_SPEED_UP") / 100.0

    def _spoolup_time_s(self) -> float:
        return 0.5

    def _takeoff_ramp_time_s(self) -> float:
        return 1.0

    @property
    def custom_mode(self) -> int:
        """Heartbeat custom_mode: the copter mode number."""
        return _MODE_NUMBER[self.mode]

    @property
    def autopilot_type(self) -> int:
        return mav.MAV_AUTOPILOT_ARDUPILOTMEGA

    def on_takeoff_complete(self) -> None:
        super().on_takeoff_complete()
        self.set_mode("guided", Behaviour.HOLD)
        self.hold_sp = (self.hold_sp[0], self.hold_sp[1], self.takeoff_target_z)

    # ---------------------------------------------------------------- setpoints
    def _enter_guided_setpoints(self) -> None:
        if self.mode == "guided" and self.behaviour != Behaviour.TAKEOFF:
            self.behaviour = Behaviour.OFFBOARD

    def set_attitude_target(self, q_wxyz: tuple[float, float, float, float], thrust: float,
                            type_mask: int) -> bool:
        ok = super().set_attitude_target(q_wxyz, thrust, type_mask)
        if ok:
            self._enter_guided_setpoints()
        return ok

    def set_position_target(self, pos: Vec3, vel: Vec3, acc: Vec3, yaw_rad: float,
                            type_mask: int) -> bool:
        ok = super().set_position_target(pos, vel, acc, yaw_rad, type_mask)
        if ok:
            self._enter_guided_setpoints()
        return ok

    def attitude_setpoint_output(self) -> tuple[float, float, float, float]:
        roll, pitch, yaw, thrust = self.att_sp
        if int(self.params.get("GUID_OPTIONS")) & 8:
            return roll, pitch, yaw, thrust
        up = self.params.get("WPNAV_SPEED_UP") / 100.0
        dn = self.params.get("WPNAV_SPEED_DN") / 100.0
        climb = (thrust - 0.5) * 2.0 * (up if thrust >= 0.5 else dn)
        p = self.plant
        self.controller.update(
            pos=(p.x_m, p.y_m, p.z_m), vel=(p.vx_m_s, p.vy_m_s, p.vz_m_s),
            acc=(p.ax_m_s2, p.ay_m_s2, p.az_m_s2), pos_sp=(NAN, NAN, NAN),
            vel_ff=(NAN, NAN, -climb), acc_ff=(0.0, 0.0, NAN), yaw_sp=yaw,
            hover_thrust=self.hover_thrust(), dt_s=self.dt_s)
        tilt = max(math.cos(roll) * math.cos(pitch), 0.5)
        return roll, pitch, yaw, min(-self.controller.thr_sp[2] / tilt, 1.0)

    # ---------------------------------------------------------------- periodic
    def flavour_tick(self, now_s: float) -> None:
        p = self.params.get
        plant = self.plant
        if not self.landed:
            self.flew_since_arm = True
        if (self.behaviour == Behaviour.OFFBOARD and self.sp_kind == SetpointKind.ATTITUDE
                and now_s - self.sp_time_s > p("GUID_TIMEOUT")):
            self.event("guided_timeout", last_setpoint_s=round(self.sp_time_s, 6),
                       action="level_hover")
            self.set_mode("guided", Behaviour.LEVEL_HOVER)
        if (p("MOT_HOVER_LEARN") >= 1 and not self.landed and self.armed
                and abs(plant.vz_m_s) < 0.5 and abs(plant.roll_rad) < 0.087
                and abs(plant.pitch_rad) < 0.087 and self.thrust_out > 0.0):
            e = self.params.entry("MOT_THST_HOVER")
            a = self.dt_s / (self.dt_s + _HOVER_LEARN_TC_S)
            e.value = min(max(e.value + a * (self.thrust_out - e.value), e.min_value),
                          e.max_value)
        if self.armed and self.landed and self._contact_since_s is not None:
            if self.flew_since_arm and self.behaviour == Behaviour.LAND:
                self.disarm("land_complete")
            elif (now_s - max(self.armed_at_s, self._contact_since_s) >= p("DISARM_DELAY") > 0
                  and self.behaviour != Behaviour.TAKEOFF):
                self.disarm("auto_disarm")

    # ---------------------------------------------------------------- commands
    def _command_handlers(self) -> dict[int, Callable[[list[float]], int]]:
        return {**super()._command_handlers(), mav.MAV_CMD_DO_SET_SERVO: self._cmd_servo}

    def _cmd_arm(self, prm: list[float]) -> int:
        if not math.isfinite(prm[0]) or prm[0] not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        force = prm[1] == _FORCE_MAGIC
        if prm[0] == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not force and (not self.landed or self.mode == "land"):
                return mav.MAV_RESULT_FAILED
            self.flew_since_arm = False
            self.arm()
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return mav.MAV_RESULT_FAILED
        self.disarm("forced" if force else "command")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_takeoff(self, prm: list[float]) -> int:
        alt = prm[6]
        if not math.isfinite(alt) or not 0.1 <= alt <= 100.0:
            return mav.MAV_RESULT_DENIED
        if self.mode != "guided" or not self.armed or not self.landed:
            return mav.MAV_RESULT_FAILED
        self.start_takeoff(alt)
        self.set_mode("guided", Behaviour.TAKEOFF)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, prm: list[float]) -> int:
        base, num = prm[0], prm[1]
        if not (math.isfinite(base) and math.isfinite(num)):
            return mav.MAV_RESULT_DENIED
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        name = ARDUPILOT_MODES.get(int(num))
        if name is None or (name == "stabilize" and not self.landed):
            return mav.MAV_RESULT_FAILED
        if name == "land":
            return self._cmd_land(prm)
        self.set_mode(name, _BEHAVIOUR[name])
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_gripper(self, prm: list[float]) -> int:
        action = prm[1]
        if self.params.get("GRIP_ENABLE") < 0.5:
            return mav.MAV_RESULT_FAILED
        if not math.isfinite(action) or action not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        if action == 0.0:
            self.schedule_release("DO_GRIPPER")
        else:
            self.event("gripper_grab")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_servo(self, prm: list[float]) -> int:
        instance, pwm = prm[0], prm[1]
        if not (math.isfinite(instance) and math.isfinite(pwm)) or instance < 1 or pwm < 0:
            return mav.MAV_RESULT_DENIED
        function = f"SERVO{int(instance)}_FUNCTION"
        if function in self.params and int(self.params.get(function)) not in _SET_SERVO_FUNCTIONS:
            return mav.MAV_RESULT_FAILED  # the output is in use (a motor, ...): refused
        cfg = self.plant.cfg
        if int(instance) == cfg.release_servo_instance and pwm >= cfg.release_servo_pwm_us:
            self.schedule_release("DO_SET_SERVO")
        return mav.MAV_RESULT_ACCEPTED
