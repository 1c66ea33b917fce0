"""SimVehicle in-process API: mocap, vision, heartbeat, payload-drop response, speed."""

from __future__ import annotations

import itertools
import statistics
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.wire.pose import Pose
from sitl import PlantConfig, SimVehicle

ARM = [1.0, 0, 0, 0, 0, 0, 0]
POS_ONLY = 0b110111111000


def _hover(payload_kg: float, seed: int = 0) -> SimVehicle:
    v = SimVehicle(PlantConfig(payload_mass_kg=payload_kg, seed=seed))
    v.handle_command_long(400, ARM)
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(15.0)
    return v


def _drop_excursion_m(payload_kg: float, *, offboard: bool) -> float:
    """Peak altitude above the 1 m reference within 7.7 s of DO_GRIPPER release."""
    v = _hover(payload_kg)
    if offboard:
        for _ in range(5):
            v.set_position_target_local_ned(x_m=0, y_m=0, z_m=-1.0, yaw_rad=0, type_mask=POS_ONLY)
            v.step(0.05)
        assert v.handle_command_long(176, [1, 6, 0, 0, 0, 0, 0]) == 0
    v.step(0.0)
    v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0])
    peak = -1.0
    for i in range(770):
        if offboard and i % 5 == 0:
            v.set_position_target_local_ned(x_m=0, y_m=0, z_m=-1.0, yaw_rad=0, type_mask=POS_ONLY)
        v.step(0.01)
        peak = max(peak, -v.state().position_ned_m[2])
    return peak - 1.0


def test_vehicle_drop_excursion_same_order_as_paper() -> None:
    """No DOB, PX4 default gains: 95 g / 145 g drops rise 5–25 cm (paper: 16.9 / 23.2 cm).

    Measured with the default plant: ≈8.4 cm and ≈12.8 cm, in hold and in offboard position
    (linear theory of the PX4 z loop with this plant's thrust slope gives 12.6 cm for 145 g).
    """
    small = _drop_excursion_m(0.095, offboard=False)
    large = _drop_excursion_m(0.145, offboard=True)
    assert 0.05 < small < 0.25
    assert 0.08 < large < 0.30
    assert large > small * 1.3


def test_vehicle_mocap_rate_latency_noise() -> None:
    """Mocap: 100 Hz, seq increments, latency applied, noise ≈ mocap_noise_m, z up."""
    v = _hover(0.0)
    v.mocap_poses()
    v.step(1.0)
    poses = v.mocap_poses(epoch_offset_us=1_000_000_000)
    assert 99 <= len(poses) <= 101
    assert all(isinstance(p, Pose) for p in poses)
    assert [b.seq - a.seq for a, b in itertools.pairwise(poses)] == [1] * (len(poses) - 1)
    assert poses[-1].t_us - 1_000_000_000 <= round((v.time_s - 0.005) * 1e6) + 1
    assert statistics.mean(p.z_m for p in poses) == pytest.approx(1.0, abs=0.01)
    sd = statistics.pstdev(p.x_m for p in poses)
    assert 0.0002 < sd < 0.001


def test_vehicle_mocap_dropout_suppresses_frames() -> None:
    """mocap_dropout(duration) suppresses samples, then they resume with a seq gap."""
    v = SimVehicle(PlantConfig())
    v.step(0.2)
    v.mocap_poses()
    v.mocap_dropout(0.5)
    v.step(0.5)
    assert v.mocap_poses() == []
    v.step(0.2)
    after = v.mocap_poses()
    assert len(after) >= 15
    assert "mocap_dropout" in [e["kind"] for e in v.events]


def test_vehicle_vision_pose_counted_and_logged() -> None:
    """receive_vision_pose counts arrivals; start, loss and resumption are events."""
    v = SimVehicle(PlantConfig())
    for _ in range(10):
        v.receive_vision_pose(x_ned_m=0.0, y_ned_m=0.0, z_ned_m=0.0)
        v.step(0.01)
    s = v.state()
    assert s.vision_pose_count == 10
    assert s.vision_last_time_s == pytest.approx(0.09)
    v.step(1.0)
    v.receive_vision_pose(x_ned_m=0.0, y_ned_m=0.0, z_ned_m=0.0)
    kinds = [e["kind"] for e in v.events]
    assert kinds.count("vision_started") == 1
    assert "vision_lost" in kinds
    assert "vision_resumed" in kinds


def test_vehicle_heartbeat_fields_px4() -> None:
    """Heartbeat: type 2, autopilot 12, CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed."""
    v = SimVehicle(PlantConfig())
    typ, ap, base, custom, status = v.heartbeat_fields()
    assert (typ, ap, base, status) == (2, 12, 1, mavlink.MAV_STATE_STANDBY)
    assert custom == (4 << 16) | (3 << 24)
    v.handle_command_long(400, ARM)
    _, _, base, _, status = v.heartbeat_fields()
    assert base == 129
    assert status == mavlink.MAV_STATE_ACTIVE


def test_vehicle_state_fields() -> None:
    """state() reports mass, payload, hover thrust truth, battery voltage and the events list."""
    v = _hover(0.145)
    s = v.state()
    assert s.mass_kg == pytest.approx(1.495)
    assert s.payload_attached
    assert s.hover_thrust_true == pytest.approx(v.hover_thrust_true())
    assert 0.54 < s.hover_thrust_true < 0.58
    assert s.hover_thrust_used == 0.5
    assert 14.0 < s.battery_voltage_v < 16.9
    assert s.thrust_norm == pytest.approx(s.hover_thrust_true, abs=0.02)
    assert abs(sum(c * c for c in s.q_wxyz) - 1.0) < 1e-9
    assert {"armed", "mode", "takeoff_complete"} <= {e["kind"] for e in v.events}


def test_vehicle_hover_thrust_estimator_converges() -> None:
    """With the PX4-like estimator on, the hover thrust used converges to the truth (±0.02)."""
    v = SimVehicle(PlantConfig(payload_mass_kg=0.145), hover_thrust_estimator=True)
    v.handle_command_long(400, ARM)
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(15.0)
    s = v.state()
    assert v.params.get("MPC_USE_HTE") == 1
    assert s.hover_thrust_used == pytest.approx(s.hover_thrust_true, abs=0.02)


def test_vehicle_step_rejects_bad_dt() -> None:
    """step() with a negative or NaN dt raises ValueError."""
    v = SimVehicle(PlantConfig())
    with pytest.raises(ValueError):
        v.step(-0.1)
    with pytest.raises(ValueError):
        v.step(float("nan"))


def test_vehicle_faster_than_real_time() -> None:
    """A 20 s takeoff/hover/drop flight in 10 ms steps runs ≥ 50× faster than real time."""
    v = SimVehicle(PlantConfig(payload_mass_kg=0.145))
    v.handle_command_long(400, ARM)
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    t0 = time.perf_counter()
    for i in range(2000):
        if i == 1200:
            v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0])
        v.step(0.01)
        v.mocap_poses()
    wall = time.perf_counter() - t0
    assert 20.0 / wall >= 50.0
