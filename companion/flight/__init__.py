"""Flight sequencing: one sequencer for every flight the project flies.

:class:`~companion.flight.sequencer.FlightSequencer` engages the control law bumplessly,
streams setpoints before asking for offboard, steps the law once per mocap frame, fires a
release at a chosen frame and hands back. It talks to the vehicle through the small
:class:`~companion.flight.vehicle.FlightVehicle` protocol, with two adapters: the daemon's
MAVSDK link (:mod:`companion.daemon.flight_vehicle`) and the in-process SITL vehicle
(:mod:`companion.flight.sim`).
"""

from __future__ import annotations

from companion.flight.sequencer import EngageInfo, FlightSequencer, Phase, SampleRecorder
from companion.flight.vehicle import FlightVehicle, Frame

__all__ = [
    "EngageInfo",
    "FlightSequencer",
    "FlightVehicle",
    "Frame",
    "Phase",
    "SampleRecorder",
]
