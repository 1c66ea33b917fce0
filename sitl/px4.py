"""PX4 v1.16 flavour: commander modes, arming rules, offboard, payload deliverer.

Modes (``custom_mode = main << 16 | sub << 24``): position (3), auto.takeoff (4/2),
auto.loiter = hold (4/3), auto.land (4/6), offboard (6). The vehicle boots in hold. Position
mode behaves as hold: there is no RC, so it acts as if the sticks were centred. Manual,
altitude, stabilized and acro need RC and are TEMPORARILY_REJECTED; mission/RTL are DENIED.

MAV_RESULT conventions: state-dependent refusals (arming in air, offboard without a setpoint
stream, ...) are TEMPORARILY_REJECTED (1, PX4's choice for transition denials); malformed or
out-of-range parameters are DENIED (2).

NAV_TAKEOFF param7 is an AMSL altitude; with home at ``home_alt_amsl_m`` (0 by default) the
target above home is ``param7 − home_alt_amsl_m``; NaN means MIS_TAKEOFF_ALT. It is accepted
while disarmed on the ground (the vehicle takes off once armed, as PX4's takeoff mode does).

The hover thrust is MPC_THR_HOVER unless the hover-thrust estimator is enabled
(MPC_USE_HTE = 1 or ``hover_thrust_estimator=True``). Note: real PX4 defaults MPC_USE_HTE to 1;
here the fixed parameter is the default so that the baseline matches a hand-set hover thrust.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl import mav
from sitl.attitude_control import RateGains
from sitl.autopilot import AutopilotCore, Behaviour
from sitl.params import ParamStore
from sitl.plant import QuadPlant
from sitl.position_control import PositionGains

__all__ = ["PX4_MODES", "Px4Autopilot"]

PX4_MODES: dict[str, tuple[int, int]] = {
    "position": (3, 0),
    "takeoff": (4, 2),
    "hold": (4, 3),
    "land": (4, 6),
    "offboard": (6, 0),
}
_BEHAVIOUR = {
    "position": Behaviour.HOLD,
    "takeoff": Behaviour.TAKEOFF,
    "hold": Behaviour.HOLD,
    "land": Behaviour.LAND,
    "offboard": Behaviour.OFFBOARD,
}
_NEEDS_RC = {1, 2, 5, 7}
_FORCE_MAGIC = 21196.0


class Px4Autopilot(AutopilotCore):
    """PX4 commander + navigator + payload deliverer emulation."""

    flavour = "px4"

    def __init__(self, plant: QuadPlant, *, events: list[dict[str, Any]],
                 use_hover_estimator: bool, home_alt_amsl_m: float = 0.0) -> None:
        params = ParamStore.px4(rate_control=plant.rigid)
        if plant.cfg.autopilot_chain == "px4":
            use_hover_estimator = True  # PX4's default MPC_USE_HTE = 1
        if use_hover_estimator:
            params.set("MPC_USE_HTE", 1)
        super().__init__(plant, params, events=events, use_hover_estimator=use_hover_estimator)
        self.home_alt_amsl_m = home_alt_amsl_m
        self.gripper_released = False  # hook closed at boot (with or without a payload)
        self.gripper_busy_until_s: float | None = None
        self.flew_since_arm = False
        self.set_mode("hold", Behaviour.HOLD)

    # ---------------------------------------------------------------- parameters
    def gains(self) -> PositionGains:
        g = self.params.get
        return PositionGains(
            pos_p_xy=g("MPC_XY_P"), pos_p_z=g("MPC_Z_P"),
            vel_p_xy=g("MPC_XY_VEL_P_ACC"), vel_i_xy=g("MPC_XY_VEL_I_ACC"),
            vel_d_xy=g("MPC_XY_VEL_D_ACC"), vel_p_z=g("MPC_Z_VEL_P_ACC"),
            vel_i_z=g("MPC_Z_VEL_I_ACC"), vel_d_z=g("MPC_Z_VEL_D_ACC"),
            thr_min=g("MPC_THR_MIN"), thr_max=g("MPC_THR_MAX"),
            thr_xy_margin=g("MPC_THR_XY_MARG"), tilt_max_rad=math.radians(g("MPC_TILTMAX_AIR")),
            vel_max_xy=g("MPC_XY_VEL_MAX"), vel_max_up=g("MPC_Z_VEL_MAX_UP"),
            vel_max_dn=g("MPC_Z_VEL_MAX_DN"),
        )

    def rate_gains(self) -> RateGains:
        if "MC_ROLL_P" not in self.params:
            return RateGains.px4_default()
        g = self.params.get
        r = math.radians
        return RateGains(
            att_p=(g("MC_ROLL_P"), g("MC_PITCH_P"), g("MC_YAW_P")),
            yaw_weight=g("MC_YAW_WEIGHT"),
            rate_max_rad_s=(r(g("MC_ROLLRATE_MAX")), r(g("MC_PITCHRATE_MAX")),
                            r(g("MC_YAWRATE_MAX"))),
            rate_p=(g("MC_ROLLRATE_P"), g("MC_PITCHRATE_P"), g("MC_YAWRATE_P")),
            rate_i=(g("MC_ROLLRATE_I"), g("MC_PITCHRATE_I"), g("MC_YAWRATE_I")),
            rate_d=(g("MC_ROLLRATE_D"), g("MC_PITCHRATE_D"), g("MC_YAWRATE_D")),
            rate_k=(g("MC_ROLLRATE_K"), g("MC_PITCHRATE_K"), g("MC_YAWRATE_K")),
            int_lim=(g("MC_RR_INT_LIM"), g("MC_PR_INT_LIM"), g("MC_YR_INT_LIM")),
            gyro_cutoff_hz=g("IMU_GYRO_CUTOFF"), dgyro_cutoff_hz=g("IMU_DGYRO_CUTOFF"),
            thr_mdl_fac=g("THR_MDL_FAC"),
        )

    def hover_param(self) -> float:
        return self.params.get("MPC_THR_HOVER")

    def hover_thrust(self) -> float:
        self.use_hover_estimator = self.params.get("MPC_USE_HTE") >= 0.5
        return super().hover_thrust()

    def land_speed_m_s(self) -> float:
        return self.params.get("MPC_LAND_SPEED")

    def takeoff_speed_m_s(self) -> float:
        return self.params.get("MPC_TKO_SPEED")

    def _land_trigger_time_s(self) -> float:
        return self.params.get("LNDMC_TRIG_TIME")

    def _spoolup_time_s(self) -> float:
        return self.params.get("COM_SPOOLUP_TIME")

    def _takeoff_ramp_time_s(self) -> float:
        return self.params.get("MPC_TKO_RAMP_T")

    # ---------------------------------------------------------------- mode reporting
    @property
    def custom_mode(self) -> int:
        """Heartbeat custom_mode, ``main << 16 | sub << 24``."""
        main, sub = PX4_MODES[self.mode]
        return (main << 16) | (sub << 24)

    @property
    def autopilot_type(self) -> int:
        return mav.MAV_AUTOPILOT_PX4

    def on_takeoff_complete(self) -> None:
        super().on_takeoff_complete()
        self.set_mode("hold", Behaviour.HOLD)
        self.hold_sp = (self.hold_sp[0], self.hold_sp[1], self.takeoff_target_z)

    # ---------------------------------------------------------------- periodic
    def flavour_tick(self, now_s: float) -> None:
        p = self.params.get
        if not self.landed:
            self.flew_since_arm = True
        if self.behaviour == Behaviour.OFFBOARD and now_s - self.sp_time_s > p("COM_OF_LOSS_T"):
            self.event("offboard_loss_failsafe", last_setpoint_s=round(self.sp_time_s, 6),
                       action="hold")
            self.set_mode("hold", Behaviour.HOLD)
        if self.armed and self.landed and self._contact_since_s is not None:
            on_ground_s = now_s - self._contact_since_s
            disarm_land, prflt = p("COM_DISARM_LAND"), p("COM_DISARM_PRFLT")
            if self.flew_since_arm and disarm_land >= 0 and on_ground_s >= disarm_land + p(
                    "LNDMC_TRIG_TIME"):
                self.disarm("auto_disarm_landed")
                self.on_landed_disarm()
            elif (not self.flew_since_arm and prflt > 0 and now_s - self.armed_at_s >= prflt
                  and self.behaviour != Behaviour.TAKEOFF
                  and not (self.behaviour == Behaviour.OFFBOARD and self.streaming())):
                self.disarm("auto_disarm_preflight")
        if self.gripper_busy_until_s is not None and now_s >= self.gripper_busy_until_s - 1e-9:
            self.gripper_busy_until_s = None

    def on_landed_disarm(self) -> None:
        if self.behaviour == Behaviour.LAND:
            self.set_mode("hold", Behaviour.HOLD)

    # ---------------------------------------------------------------- commands
    def _command_handlers(self) -> dict[int, Callable[[list[float]], int]]:
        return {**super()._command_handlers(), mav.MAV_CMD_DO_SET_ACTUATOR: self._cmd_actuator}

    def _cmd_arm(self, prm: list[float]) -> int:
        if not math.isfinite(prm[0]) or prm[0] not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        force = prm[1] == _FORCE_MAGIC
        if prm[0] == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not force:
                if not self.landed:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
                if self.behaviour == Behaviour.LAND:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
                if self.behaviour == Behaviour.OFFBOARD and not self.streaming():
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self.flew_since_arm = False
            self.arm()
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self.disarm("forced" if force else "command")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_takeoff(self, prm: list[float]) -> int:
        alt_amsl = prm[6]
        alt = (self.params.get("MIS_TAKEOFF_ALT") if not math.isfinite(alt_amsl)
               else alt_amsl - self.home_alt_amsl_m)
        if not 0.1 <= alt <= 100.0:
            return mav.MAV_RESULT_DENIED
        if not self.landed and self.behaviour != Behaviour.HOLD:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self.start_takeoff(alt)
        self.set_mode("takeoff", Behaviour.TAKEOFF)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, prm: list[float]) -> int:
        base, main_f, sub_f = prm[0], prm[1], prm[2]
        if not (math.isfinite(base) and math.isfinite(main_f)):
            return mav.MAV_RESULT_DENIED
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        main = int(main_f)
        sub = int(sub_f) if math.isfinite(sub_f) else 0
        if main in _NEEDS_RC:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        name = next((n for n, (m, s) in PX4_MODES.items()
                     if m == main and (s == sub or main != 4)), None)
        if name is None:
            return mav.MAV_RESULT_DENIED
        if name == "offboard" and not self.streaming():
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "takeoff":
            return self._cmd_takeoff([math.nan] * 7)
        if name == "land":
            return self._cmd_land(prm)
        self.set_mode(name, _BEHAVIOUR[name])
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_gripper(self, prm: list[float]) -> int:
        action = prm[1]
        if self.params.get("PD_GRIPPER_TYPE") < 0:
            return mav.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(action) or action not in (0.0, 1.0):
            return mav.MAV_RESULT_DENIED
        release = action == 0.0
        now = self.now_s
        if self.gripper_busy_until_s is None and self.gripper_released == release:
            return mav.MAV_RESULT_ACCEPTED
        due = now + self.params.get("PD_GRIPPER_TO")
        if self.gripper_busy_until_s is not None:
            due = self.gripper_busy_until_s
        self.gripper_released = release
        self.gripper_busy_until_s = due
        if release:
            self.schedule_release("DO_GRIPPER")
        else:
            self.event("gripper_grab")
        self.pending_acks.append((due, mav.MAV_CMD_DO_GRIPPER, mav.MAV_RESULT_ACCEPTED))
        return mav.MAV_RESULT_IN_PROGRESS

    def _cmd_actuator(self, prm: list[float]) -> int:
        offset = prm[6] if math.isfinite(prm[6]) else 0.0
        if offset < 0 or offset != int(offset):
            return mav.MAV_RESULT_DENIED
        cfg = self.plant.cfg
        idx = cfg.release_actuator_index - 1 - int(offset) * 6
        if 0 <= idx < 6:
            value = prm[idx]
            if math.isfinite(value) and value >= cfg.release_actuator_threshold:
                self.gripper_released = True
                self.schedule_release("DO_SET_ACTUATOR")
        return mav.MAV_RESULT_ACCEPTED

