"""Unmodified MAVSDK 4.1 (asyncio API) flies ``python -m sitl`` running in another process."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from sitl_process import SitlHandle, query_json, running_sitl, sitl_zenoh_session

_PAYLOAD_TOML = "payload_mass_kg = 0.19\n"
_MAV_CMD_DO_SET_SERVO = 183
_MAV_CMD_DO_GRIPPER = 211
_GRIPPER_ACTION_RELEASE = 0


class _Drone:
    """MAVSDK plugins of one connected system, plus telemetry helpers."""

    def __init__(self, system: System) -> None:
        self.system = system
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.offboard = OffboardAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.param = ParamAsync(system)

    async def alt_m(self) -> float:
        pv = await self.telemetry.position_velocity_ned()
        return float(-pv.position.down_m)

    async def wait_for(self, what: str, cond: Callable[[], Awaitable[bool]],
                       timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not await cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            await asyncio.sleep(0.1)

    async def send_command_long(self, command: int, *params: float) -> dict[str, Any]:
        """COMMAND_LONG through mavlink_direct; returns the final COMMAND_ACK's fields."""
        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": 1, "target_component": 1, "command": command,
                  "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        msg = MavlinkMessage(message_name="COMMAND_LONG", system_id=0, component_id=0,
                             target_system_id=1, target_component_id=1,
                             fields_json=json.dumps(fields))
        ack = await self.direct.send_command(msg)
        return dict(json.loads(ack.fields_json))

    async def max_alt_m(self, duration_s: float) -> float:
        end, best = time.monotonic() + duration_s, -1e9
        while time.monotonic() < end:
            best = max(best, await self.alt_m())
            await asyncio.sleep(0.05)
        return best


async def _connect(sitl: SitlHandle) -> AsyncIterator[_Drone]:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(sitl.mavsdk_url)
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        drone = _Drone(system)
        try:
            yield drone
        finally:
            for plugin in (drone.offboard, drone.direct):
                plugin.destroy()


async def _ready_and_takeoff(drone: _Drone, alt_m: float) -> None:
    async for health in drone.telemetry.subscribe_health():
        if health.is_armable and health.is_local_position_ok and health.is_home_position_ok:
            break
    await drone.action.set_takeoff_altitude(alt_m)
    await drone.action.arm()
    await drone.wait_for("armed", drone.telemetry.armed, 3.0)
    await drone.action.takeoff()

    async def at_altitude() -> bool:
        return abs(await drone.alt_m() - alt_m) < 0.1 and await drone.telemetry.in_air()

    await drone.wait_for(f"altitude {alt_m} m", at_altitude, 15.0)


async def _attitude_then_position(drone: _Drone, sitl: SitlHandle, session: Any,
                                  offboard_mode: FlightMode) -> None:
    hover = query_json(session, sitl.state_key)["hover_thrust_true"]
    await drone.offboard.set_attitude(Attitude(roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0,
                                               thrust_value=hover + 0.06))
    await drone.offboard.start()

    async def in_offboard() -> bool:
        return bool(await drone.telemetry.flight_mode() == offboard_mode)

    await drone.wait_for("offboard mode", in_offboard, 3.0)
    alt0 = await drone.alt_m()
    await asyncio.sleep(1.0)
    assert await drone.alt_m() > alt0 + 0.05, "thrust above hover did not climb"

    await drone.offboard.set_position_ned(PositionNedYaw(north_m=0.0, east_m=0.0, down_m=-1.0,
                                                         yaw_deg=0.0))

    async def settled_at_1m() -> bool:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            if abs(await drone.alt_m() - 1.0) > 0.1:
                return False
            await asyncio.sleep(0.05)
        return True

    await drone.wait_for("position setpoint 1 m", settled_at_1m, 10.0)


async def _land_and_disarm(drone: _Drone) -> None:
    await drone.action.land()

    async def on_ground() -> bool:
        return not await drone.telemetry.in_air()

    await drone.wait_for("landed", on_ground, 10.0)
    if await drone.telemetry.armed():
        await drone.action.disarm()

    async def disarmed() -> bool:
        return not await drone.telemetry.armed()

    await drone.wait_for("disarmed", disarmed, 3.0)


async def _release_and_check(drone: _Drone, sitl: SitlHandle, session: Any,
                             command: int, *params: float) -> None:
    before = await drone.alt_m()
    assert query_json(session, sitl.state_key)["payload_attached"] is True
    ack = await drone.send_command_long(command, *params)
    assert ack["result"] == 0, ack
    peak = await drone.max_alt_m(2.5)
    assert peak > before + 0.05, f"no upward excursion after release: {before} -> {peak}"
    state = query_json(session, sitl.state_key)
    assert state["payload_attached"] is False
    assert state["mass_kg"] == pytest.approx(1.35, abs=1e-6)


def _plant(tmp_path: Path) -> Path:
    path = tmp_path / "plant.toml"
    path.write_text(_PAYLOAD_TOML, encoding="utf-8")
    return path


@pytest.mark.slow
async def test_sitl_mavsdk_px4_flight(tmp_path: Path) -> None:
    """PX4: discover, arm, take off to 1 m, offboard attitude and position, gripper, land."""
    with running_sitl(autopilot="px4", plant=_plant(tmp_path)) as sitl, \
            sitl_zenoh_session(sitl) as session:
        async for drone in _connect(sitl):
            assert await drone.system.is_connected()
            await _ready_and_takeoff(drone, 1.0)
            await _attitude_then_position(drone, sitl, session, FlightMode.OFFBOARD)
            await _release_and_check(drone, sitl, session, _MAV_CMD_DO_GRIPPER, 1.0,
                                     _GRIPPER_ACTION_RELEASE)
            await drone.offboard.stop()
            await _land_and_disarm(drone)
        events = sitl.read_events()
    commands = {(e["command"], e["result"]) for e in events
                if e["source"] == "endpoint" and e["kind"] in ("command", "command_ack")}
    assert (_MAV_CMD_DO_GRIPPER, 5) in commands  # IN_PROGRESS first ...
    assert (_MAV_CMD_DO_GRIPPER, 0) in commands  # ... then ACCEPTED
    counts = [e for e in events if e["kind"] == "counts"][-1]
    assert counts["set_attitude_target"] > 10
    assert counts["set_position_target_local_ned"] > 10
    assert any(e["kind"] == "payload_released" for e in events)


@pytest.mark.slow
async def test_sitl_mavsdk_ardupilot_flight(tmp_path: Path) -> None:
    """ArduPilot: the same flight in GUIDED, payload released with DO_SET_SERVO."""
    with running_sitl(autopilot="ardupilot", plant=_plant(tmp_path)) as sitl, \
            sitl_zenoh_session(sitl) as session:
        async for drone in _connect(sitl):
            # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate.
            await drone.param.set_param_int("GUID_OPTIONS", 8)
            assert await drone.param.get_param_int("GUID_OPTIONS") == 8
            await _ready_and_takeoff(drone, 1.0)
            await _attitude_then_position(drone, sitl, session, FlightMode.OFFBOARD)
            await _release_and_check(drone, sitl, session, _MAV_CMD_DO_SET_SERVO, 9.0, 1900.0)
            await _land_and_disarm(drone)
        events = sitl.read_events()
    assert any(e["kind"] == "payload_released" for e in events)
    assert any(e.get("mode") == "guided" for e in events if e["kind"] == "mode")
