"""What the flight sequencer needs of a vehicle, and the frames it steps on."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from companion.control.law import Setpoint
from companion.wire.pose import Pose

__all__ = ["FlightVehicle", "Frame"]


@dataclass(frozen=True, slots=True)
class Frame:
    """One mocap pose and the time (s) the control law stamps it with: the receive time on
    the daemon's monotonic clock, or the simulation clock in-process."""

    pose: Pose
    t_s: float


class FlightVehicle(Protocol):
    """The vehicle as the sequencer sees it. Every method returns at once: a command whose
    outcome takes time (offboard entry, the release ack) is observed later, through
    :meth:`in_offboard` or the adapter's own record."""

    @property
    def hover_thrust(self) -> float:
        """The autopilot's hover thrust (normalised 0..1)."""
        ...

    def commanded_thrust(self) -> float | None:
        """The collective thrust the autopilot is commanding now (normalised 0..1), if it
        reports one: where thrust-mode control starts bumplessly."""
        ...

    def send_setpoint(self, setpoint: Setpoint) -> None:
        """Hand one offboard setpoint to the autopilot."""
        ...

    def forward_pose(self, pose: Pose) -> None:
        """Forward the newest mocap pose to the autopilot's estimator."""
        ...

    def request_offboard(self) -> None:
        """Ask for offboard (PX4) / GUIDED (ArduPilot); the setpoints already stream."""
        ...

    def in_offboard(self) -> bool:
        """The autopilot reports offboard (GUIDED) now."""
        ...

    def release_payload(self) -> None:
        """Send the release command (gripper or servo)."""
        ...
