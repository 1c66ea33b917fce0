"""The daemon's adapter of the flight sequencer's vehicle: the MAVSDK link.

Every method returns at once (the sequencer runs inside the control loop): offboard entry is
requested here and carried out by the handler that engaged (:mod:`companion.daemon.offboard`,
which awaits MAVSDK's ``offboard.start``); the release command's ack is awaited by the drop
sequence through :attr:`MavsdkFlightVehicle.release_ack`.
"""

from __future__ import annotations

import asyncio
from typing import Any

from companion.control.law import Setpoint
from companion.daemon.vehicle_link import VehicleLink
from companion.wire.pose import Pose

__all__ = ["MavsdkFlightVehicle"]


class MavsdkFlightVehicle:
    """``link``: the connected :class:`~companion.daemon.vehicle_link.VehicleLink`."""

    def __init__(self, link: VehicleLink) -> None:
        self.link = link
        #: Set when the sequencer asks for offboard; cleared by whoever carries it out.
        self.offboard_requested = asyncio.Event()
        #: The release command in flight: its final COMMAND_ACK fields.
        self.release_ack: asyncio.Task[dict[str, Any]] | None = None
        self._release_command = link.release_command()

    @property
    def hover_thrust(self) -> float:
        return self.link.hover_thrust

    def commanded_thrust(self) -> float | None:
        return self.link.commanded_thrust()

    def send_setpoint(self, setpoint: Setpoint) -> None:
        sp = setpoint
        if sp.mode == "thrust":
            self.link.send_attitude(
                roll_deg=sp.roll_deg,
                pitch_deg=sp.pitch_deg,
                yaw_deg=sp.yaw_deg,
                thrust=sp.thrust_norm,
            )
        else:
            self.link.send_position_ned(
                north_m=sp.x_ned_m, east_m=sp.y_ned_m, down_m=sp.z_ned_m, yaw_deg=sp.yaw_deg
            )

    def forward_pose(self, pose: Pose) -> None:
        self.link.send_vision(pose)

    def request_offboard(self) -> None:
        self.offboard_requested.set()

    def in_offboard(self) -> bool:
        return self.link.state.flight_mode == "OFFBOARD"

    def release_payload(self) -> None:
        self.release_ack = asyncio.create_task(
            self.link.send_release(self._release_command), name="release_ack"
        )
