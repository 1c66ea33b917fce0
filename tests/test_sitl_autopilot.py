"""Autopilot emulation of the built-in SITL: PX4 and ArduPilot flavours (in-process, fast)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import PlantConfig, SimVehicle

NAN = math.nan
ARM = [1.0, 0, 0, 0, 0, 0, 0]
POS_ONLY = 0b110111111000  # position + yaw, ignore velocity/acceleration/yaw rate


def _kinds(v: SimVehicle) -> list[str]:
    return [e["kind"] for e in v.events]


def _px4_hover(alt_m: float = 1.0, **cfg: float) -> SimVehicle:
    v = SimVehicle(PlantConfig(**cfg))
    assert v.handle_command_long(400, ARM) == mavlink.MAV_RESULT_ACCEPTED
    assert v.handle_command_long(22, [0, 0, 0, 0, 0, 0, alt_m]) == mavlink.MAV_RESULT_ACCEPTED
    v.step(12.0)
    return v


def _stream_position(v: SimVehicle, z_m: float, seconds: float, x_m: float = 0.0) -> None:
    for _ in range(round(seconds / 0.05)):
        v.set_position_target_local_ned(x_m=x_m, y_m=0.0, z_m=z_m, yaw_rad=0.0,
                                        type_mask=POS_ONLY)
        v.step(0.05)


def test_px4_armed_idle_stays_on_ground() -> None:
    """Unarmed and armed-idle vehicles stay at z = 0, landed."""
    v = SimVehicle(PlantConfig())
    v.step(2.0)
    assert v.state().position_ned_m[2] == 0.0
    assert v.handle_command_long(400, ARM) == mavlink.MAV_RESULT_ACCEPTED
    v.step(5.0)
    s = v.state()
    assert s.armed
    assert s.position_ned_m[2] == 0.0
    assert s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_px4_preflight_auto_disarm() -> None:
    """Armed on the ground without taking off → disarmed after COM_DISARM_PRFLT (10 s)."""
    v = SimVehicle(PlantConfig())
    v.handle_command_long(400, ARM)
    v.step(10.5)
    assert not v.state().armed
    assert any(e.get("reason") == "auto_disarm_preflight" for e in v.events)


def test_px4_takeoff_reaches_1m_and_holds() -> None:
    """NAV_TAKEOFF to 1 m reaches 1.0 ± 0.05 m, switches to hold and holds."""
    v = _px4_hover(1.0)
    s = v.state()
    assert s.flight_mode == "hold"
    assert s.custom_mode == (4 << 16) | (3 << 24)
    assert -s.position_ned_m[2] == pytest.approx(1.0, abs=0.05)
    assert s.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    zs = []
    for _ in range(50):
        v.step(0.1)
        zs.append(-v.state().position_ned_m[2])
    assert max(abs(z - 1.0) for z in zs) < 0.02


def test_px4_takeoff_reports_takeoff_landed_state() -> None:
    """During the climb EXTENDED_SYS_STATE reports TAKEOFF (3)."""
    v = SimVehicle(PlantConfig())
    v.handle_command_long(400, ARM)
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(1.6)
    assert v.state().landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF


def test_px4_land_lands_and_disarms() -> None:
    """NAV_LAND descends, detects landing and auto-disarms (COM_DISARM_LAND)."""
    v = _px4_hover(1.0)
    assert v.handle_command_long(21, [0] * 7) == mavlink.MAV_RESULT_ACCEPTED
    v.step(1.0)
    assert v.state().landed_state == mavlink.MAV_LANDED_STATE_LANDING
    v.step(8.0)
    s = v.state()
    assert s.position_ned_m[2] == 0.0
    assert not s.armed
    assert "landed" in _kinds(v)
    assert any(e.get("reason") == "auto_disarm_landed" for e in v.events)


def test_px4_arm_refused_in_air_and_disarm_refused_in_air() -> None:
    """Disarm in air is TEMPORARILY_REJECTED unless forced; bad param1 is DENIED."""
    v = _px4_hover(1.0)
    assert v.handle_command_long(400, [0, 0, 0, 0, 0, 0, 0]) == (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    assert v.handle_command_long(400, [NAN] * 7) == mavlink.MAV_RESULT_DENIED
    assert v.handle_command_long(400, [0.5, 0, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_DENIED
    assert v.state().armed


def test_px4_offboard_requires_stream() -> None:
    """DO_SET_MODE offboard is refused until setpoints stream (> 2 Hz)."""
    v = SimVehicle(PlantConfig())
    assert v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0]) == (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.0)
    assert v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    assert v.state().custom_mode == 6 << 16


def test_px4_offboard_attitude_thrust_climbs_and_loss_goes_hold() -> None:
    """Attitude+thrust streaming in offboard flies; loss > COM_OF_LOSS_T → hold, logged."""
    v = _px4_hover(1.0)
    for _ in range(10):
        v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.56)
        v.step(0.05)
    assert v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    z0 = v.state().position_ned_m[2]
    for _ in range(20):
        v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.56)
        v.step(0.05)
    s = v.state()
    assert s.flight_mode == "offboard"
    assert s.thrust_norm == pytest.approx(0.56)
    assert s.position_ned_m[2] < z0 - 0.1  # climbed
    v.step(0.9)
    assert v.state().flight_mode == "offboard"
    v.step(0.3)
    assert v.state().flight_mode == "hold"
    ev = [e for e in v.events if e["kind"] == "offboard_loss_failsafe"]
    assert len(ev) == 1
    assert ev[0]["action"] == "hold"


def test_px4_offboard_position_tracks() -> None:
    """Position setpoints in offboard are tracked (1 m step in x and z within 5 cm)."""
    v = _px4_hover(1.0)
    _stream_position(v, -1.0, 0.5)
    assert v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    _stream_position(v, -2.0, 8.0, x_m=1.0)
    x, _, z = v.state().position_ned_m
    assert x == pytest.approx(1.0, abs=0.05)
    assert z == pytest.approx(-2.0, abs=0.05)


def test_px4_offboard_velocity_only_type_mask() -> None:
    """A velocity-only setpoint (position bits ignored) climbs at the commanded rate."""
    v = _px4_hover(1.0)
    mask = 0b110111000111
    for _ in range(10):
        v.set_position_target_local_ned(vz_m_s=-0.5, type_mask=mask)
        v.step(0.05)
    v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0])
    for _ in range(40):
        v.set_position_target_local_ned(vz_m_s=-0.5, type_mask=mask)
        v.step(0.05)
    assert v.state().velocity_ned_m_s[2] == pytest.approx(-0.5, abs=0.05)


def test_px4_gripper_in_progress_then_accepted() -> None:
    """DO_GRIPPER: IN_PROGRESS, ACCEPTED after PD_GRIPPER_TO; mass drops; repeat ACCEPTED."""
    v = _px4_hover(1.0, payload_mass_kg=0.145)
    t0 = v.time_s
    assert v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_IN_PROGRESS
    assert v.pop_command_acks() == []
    v.step(0.03)
    assert v.state().payload_attached
    v.step(0.05)
    s = v.state()
    assert not s.payload_attached
    assert s.mass_kg == pytest.approx(1.35)
    released = next(e for e in v.events if e["kind"] == "payload_released")
    assert 0.04 - 1e-3 <= released["released_at_s"] - t0 <= 0.06 + 1e-3
    v.step(0.8)
    assert v.pop_command_acks() == []
    v.step(0.15)
    assert v.pop_command_acks() == [(211, mavlink.MAV_RESULT_ACCEPTED)]
    assert v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    assert v.handle_command_long(211, [1, NAN, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_DENIED


def test_px4_set_actuator_releases() -> None:
    """DO_SET_ACTUATOR on the configured index releases; NaN values change nothing."""
    v = _px4_hover(1.0, payload_mass_kg=0.095)
    assert v.handle_command_long(187, [NAN] * 7) == mavlink.MAV_RESULT_ACCEPTED
    v.step(0.2)
    assert v.state().payload_attached
    assert v.handle_command_long(187, [1.0, NAN, NAN, NAN, NAN, NAN, 0]) == (
        mavlink.MAV_RESULT_ACCEPTED)
    v.step(0.2)
    assert not v.state().payload_attached
    assert "release_command" in _kinds(v)


def test_px4_nan_and_unsupported_commands_never_raise() -> None:
    """NaN params, short param lists and unknown commands give a MAV_RESULT, no exception."""
    v = SimVehicle(PlantConfig())
    for cmd in (400, 22, 21, 176, 211, 187, 183, 512, 511, 12345):
        for prm in ([NAN] * 7, [], [1.0], ["x"]):
            r = v.handle_command_long(cmd, prm)  # type: ignore[arg-type]
            assert r in (0, 1, 2, 3, 4, 5)
    assert v.handle_command_long(512, [NAN] * 7) == mavlink.MAV_RESULT_UNSUPPORTED
    assert v.handle_command_long(511, [NAN] * 7) == mavlink.MAV_RESULT_UNSUPPORTED
    assert v.handle_command_long(183, [9, 1900, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_UNSUPPORTED


def test_px4_takeoff_param7_nan_uses_mis_takeoff_alt() -> None:
    """NAV_TAKEOFF with NaN altitude climbs to MIS_TAKEOFF_ALT (set to 1.5 m here)."""
    v = SimVehicle(PlantConfig())
    v.params.set("MIS_TAKEOFF_ALT", 1.5)
    v.handle_command_long(400, ARM)
    assert v.handle_command_long(22, [NAN] * 7) == mavlink.MAV_RESULT_ACCEPTED
    v.step(12.0)
    assert -v.state().position_ned_m[2] == pytest.approx(1.5, abs=0.05)


def test_params_px4_order_types_and_nan() -> None:
    """PX4 params: defaults, MAV_PARAM_TYPE, stable index, NaN set ignored, ints rounded."""
    v = SimVehicle(PlantConfig())
    p = v.params
    names = [n for n, _, _ in p.list()]
    assert names.index("MPC_XY_P") == p.index_of("MPC_XY_P")
    assert p.by_index(p.index_of("COM_OF_LOSS_T")) is p.entry("COM_OF_LOSS_T")
    assert p.get("MPC_XY_VEL_P_ACC") == 1.8
    assert p.get("MPC_Z_VEL_I_ACC") == 2.0
    assert p.get("PD_GRIPPER_TO") == 1.0
    assert p.entry("MPC_THR_HOVER").param_type == mavlink.MAV_PARAM_TYPE_REAL32
    assert p.entry("COM_OBL_RC_ACT").param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert p.set("MPC_THR_HOVER", NAN) == 0.5
    assert p.set("COM_OBL_RC_ACT", 1.4) == 1.0
    assert p.set("NO_SUCH_PARAM", 1.0) is None


def _ap_guided_hover(**cfg: float) -> SimVehicle:
    v = SimVehicle(PlantConfig(**cfg), autopilot="ardupilot")
    assert v.handle_command_long(176, [1, 4, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    assert v.handle_command_long(400, ARM) == mavlink.MAV_RESULT_ACCEPTED
    assert v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0]) == mavlink.MAV_RESULT_ACCEPTED
    v.step(10.0)
    return v


def test_ardupilot_guided_takeoff_and_heartbeat() -> None:
    """ArduPilot: GUIDED (4) takeoff to 1 m; heartbeat autopilot 3, custom_mode 4."""
    v = _ap_guided_hover()
    s = v.state()
    assert -s.position_ned_m[2] == pytest.approx(1.0, abs=0.05)
    typ, ap, base, custom, _ = v.heartbeat_fields()
    assert (typ, ap, custom) == (2, 3, 4)
    assert base & 1
    assert base & 128
    assert s.flight_mode == "guided"


def test_ardupilot_takeoff_refused_outside_guided() -> None:
    """ArduPilot NAV_TAKEOFF outside GUIDED is FAILED; unknown mode numbers FAILED."""
    v = SimVehicle(PlantConfig(), autopilot="ardupilot")
    v.handle_command_long(400, ARM)
    assert v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0]) == mavlink.MAV_RESULT_FAILED
    assert v.handle_command_long(176, [1, 77, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_FAILED


def test_ardupilot_guid_options_thrust_semantics() -> None:
    """GUID_OPTIONS bit 3: thrust field is thrust; without it 0.5 means hold altitude."""
    v = _ap_guided_hover()
    z0 = v.state().position_ned_m[2]
    for _ in range(60):
        v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.5)
        v.step(0.05)
    assert v.state().position_ned_m[2] == pytest.approx(z0, abs=0.05)  # climb-rate 0
    assert v.params.set("GUID_OPTIONS", 8) == 8
    for _ in range(30):
        v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.40)
        v.step(0.05)
    s = v.state()
    assert s.thrust_norm == pytest.approx(0.40)
    assert s.position_ned_m[2] > z0 + 0.1  # 0.40 < hover thrust: sinks


def test_ardupilot_guided_timeout_level_hover() -> None:
    """No attitude target for GUID_TIMEOUT (3 s) → level hover, altitude held, logged."""
    v = _ap_guided_hover()
    assert v.params.set("GUID_TIMEOUT", 3.0) == 3.0  # ArduCopter's default (the SITL's is 1 s)
    for _ in range(10):
        v.set_attitude_target(q_wxyz=(1, 0, 0, 0), thrust_norm=0.5)
        v.step(0.05)
    z0 = v.state().position_ned_m[2]
    v.step(2.5)
    assert "guided_timeout" not in _kinds(v)
    v.step(3.0)
    assert "guided_timeout" in _kinds(v)
    s = v.state()
    assert s.position_ned_m[2] == pytest.approx(z0, abs=0.05)
    assert abs(s.roll_rad) < 0.01
    assert s.flight_mode == "guided"


def test_ardupilot_set_servo_releases() -> None:
    """DO_SET_SERVO on the hook's instance with PWM ≥ threshold releases; others do not."""
    v = _ap_guided_hover(payload_mass_kg=0.145)
    assert v.handle_command_long(183, [5, 1900, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    assert v.handle_command_long(183, [9, 1100, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    v.step(0.2)
    assert v.state().payload_attached
    assert v.handle_command_long(183, [NAN, 1900, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_DENIED
    assert v.handle_command_long(183, [9, 1900, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    v.step(0.2)
    assert not v.state().payload_attached
    assert v.state().mass_kg == pytest.approx(1.35)


def test_ardupilot_land_disarms() -> None:
    """ArduPilot LAND (9) lands and disarms."""
    v = _ap_guided_hover()
    assert v.handle_command_long(176, [1, 9, 0, 0, 0, 0, 0]) == mavlink.MAV_RESULT_ACCEPTED
    v.step(6.0)
    s = v.state()
    assert s.position_ned_m[2] == 0.0
    assert not s.armed
    assert v.heartbeat_fields()[3] == 9
