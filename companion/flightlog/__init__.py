"""MCAP flight log: JSON-schema channels (Foxglove-readable), crash-safe chunks, rotation.

Topics and fields are the contract in docs/ARCHITECTURE.md ("Flight log").
"""

from companion.flightlog.reader import (
    FlightLog,
    Record,
    read_flight_log,
    rotation_paths,
    topic_array,
)
from companion.flightlog.schemas import TOPIC_SCHEMAS, TOPICS, TopicSchema
from companion.flightlog.writer import (
    FlightLogError,
    FlightLogExistsError,
    FlightLogWriter,
    rotated_path,
)

__all__ = [
    "TOPICS",
    "TOPIC_SCHEMAS",
    "FlightLog",
    "FlightLogError",
    "FlightLogExistsError",
    "FlightLogWriter",
    "Record",
    "TopicSchema",
    "read_flight_log",
    "rotated_path",
    "rotation_paths",
    "topic_array",
]
