"""JSON Schemas of the flight-log topics (docs/ARCHITECTURE.md, "Flight log").

Every channel of a companion flight log is ``message_encoding="json"`` with a
``jsonschema`` schema, which is what Foxglove needs to open and plot the file. The schemas
describe the fields of the architecture table; they allow extra fields (the daemon may add
diagnostics) but name and type every field the report and the tests rely on.

Units: ``t_s`` seconds on the logging host's monotonic clock; positions in metres (``*_m``;
``z_m`` up-positive in the mocap world frame, ``*_ned_m`` in the autopilot's NED frame);
velocities in m/s; angles in degrees; ``thrust_norm`` normalised collective thrust in [0, 1];
``u_a1``, ``u_a2``, ``d_hat_*`` in DOB-channel units (thrust deviation or metres).

>>> sorted(TOPIC_SCHEMAS) == sorted(TOPICS)
True
>>> TOPIC_SCHEMAS["/pose"].name
'companion.Pose'
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

__all__ = [
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "TOPICS",
    "TOPIC_SCHEMAS",
    "TopicSchema",
]

#: MCAP schema encoding of every channel (MCAP registry name).
SCHEMA_ENCODING = "jsonschema"
#: MCAP message encoding of every channel.
MESSAGE_ENCODING = "json"


def _num(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _obj(
    title: str,
    description: str,
    properties: dict[str, Any],
    required: list[str],
) -> dict[str, Any]:
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
        "additionalProperties": True,
    }


_T_S = {"type": "number", "description": "monotonic time of the logging host, s"}

_POSE = _obj(
    "companion.Pose",
    "Mocap pose as received by the daemon (world frame, z up).",
    {
        "t_s": _T_S,
        "seq": {"type": "integer", "description": "publisher frame counter"},
        "x_m": _num("x position, m"),
        "y_m": _num("y position, m"),
        "z_m": _num("altitude (z up), m"),
        "qw": _num("quaternion w (body to world)"),
        "qx": _num("quaternion x"),
        "qy": _num("quaternion y"),
        "qz": _num("quaternion z"),
    },
    ["t_s", "seq", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"],
)

_TELEMETRY = _obj(
    "companion.Telemetry",
    "Autopilot telemetry (MAVLink, NED frame).",
    {
        "t_s": _T_S,
        "armed": {"type": ["boolean", "null"]},
        "flight_mode": {"type": ["string", "null"]},
        "landed_state": {"type": ["string", "null"]},
        "x_ned_m": _num("north, m"),
        "y_ned_m": _num("east, m"),
        "z_ned_m": _num("down, m"),
        "vz_ned_m_s": _num("down velocity, m/s"),
        "roll_deg": _num("roll, deg"),
        "pitch_deg": _num("pitch, deg"),
        "yaw_deg": _num("yaw, deg"),
    },
    ["t_s"],
)

_SETPOINT = _obj(
    "companion.Setpoint",
    "Setpoint sent to the autopilot: attitude + thrust (thrust mode) or NED position.",
    {
        "t_s": _T_S,
        "mode": {"type": "string", "enum": ["thrust", "position"]},
        "thrust_norm": _num("collective thrust, normalised [0, 1]"),
        "roll_deg": _num("roll, deg"),
        "pitch_deg": _num("pitch, deg"),
        "yaw_deg": _num("yaw, deg"),
        "x_ned_m": _num("north setpoint, m"),
        "y_ned_m": _num("east setpoint, m"),
        "z_ned_m": _num("down setpoint, m"),
    },
    ["t_s", "mode"],
)

_DOB = _obj(
    "companion.Dob",
    "Disturbance-observer internals, one sample per control step (DOB-channel units).",
    {
        "t_s": _T_S,
        "dob": {"type": "string", "enum": ["none", "standard", "hybrid"]},
        "mode": {"type": "string", "enum": ["thrust", "position"]},
        "z_m": _num("measured altitude, m"),
        "z_ref_m": _num("altitude reference, m"),
        "u_a1": _num("baseline control input"),
        "d_hat_o": _num("observer estimate d̂_o"),
        "d_hat_l": _num("learning signal d̂_l"),
        "d_hat_a": _num("applied estimate d̂_a (after limits)"),
        "u_a2": _num("corrected control input u_a1 − d̂_a"),
        "limited": {"type": ["boolean", "null"], "description": "a DOB limit fired"},
    },
    ["t_s", "dob", "z_m", "z_ref_m", "u_a1", "d_hat_o", "d_hat_l", "d_hat_a", "u_a2"],
)

_EXCITATION = _obj(
    "companion.Excitation",
    "Identification excitation, one sample per injected control step (DOB-channel units).",
    {
        "t_s": _T_S,
        "seq": {"type": ["integer", "null"], "description": "mocap frame counter"},
        "mode": {"type": "string", "enum": ["thrust", "position"]},
        "r": _num("excitation added to the command"),
        "u": _num("applied command u_a1 + r − d̂_a (thrust deviation or altitude setpoint)"),
        "z_m": _num("measured altitude, m"),
        "u_a1": _num("baseline control input (C's output, or the reference)"),
    },
    ["t_s", "r", "u", "z_m", "u_a1"],
)

_EVENT = _obj(
    "companion.Event",
    "A discrete event (drop_command, release_ack, failsafe, limit, mode, ...) with fields.",
    {
        "t_s": _T_S,
        "kind": {"type": "string"},
    },
    ["t_s", "kind"],
)

_DROP_REPORT = _obj(
    "companion.DropReport",
    "The mission API's drop report (companion/wire/mission.py DropReport).",
    {
        "t_s": _T_S,
        "accepted": {"type": "boolean"},
        "code": {"type": "string"},
        "error": {"type": ["string", "null"]},
        "mass_kg": _num("payload mass, kg"),
        "dob": {"type": ["string", "null"]},
        "method": {"type": ["string", "null"]},
        "l2_m": _num("sqrt(sum (z - z_ref)^2) over the 7.7 s window, m"),
        "max_dev_m": _num("max |z - z_ref| over the window, m"),
        "ss_err_m": _num("mean |z - z_ref| over the last 1 s, m"),
        "log": {"type": ["string", "null"], "description": "flight log path"},
    },
    ["accepted"],
)

_CONFIG = _obj(
    "companion.Config",
    "Snapshot of the daemon's validated configuration, written at the top of every file.",
    {},
    [],
)


@dataclass(frozen=True, slots=True)
class TopicSchema:
    """Schema record of one topic: MCAP schema ``name`` and the JSON Schema document."""

    name: str
    schema: dict[str, Any]

    def data(self) -> bytes:
        """The schema document as MCAP schema data (UTF-8 JSON)."""
        return json.dumps(self.schema, sort_keys=True).encode()


#: Topic -> schema, for every topic of the architecture table.
TOPIC_SCHEMAS: dict[str, TopicSchema] = {
    topic: TopicSchema(name=str(doc["title"]), schema=doc)
    for topic, doc in (
        ("/config", _CONFIG),
        ("/pose", _POSE),
        ("/telemetry", _TELEMETRY),
        ("/setpoint", _SETPOINT),
        ("/dob", _DOB),
        ("/excitation", _EXCITATION),
        ("/event", _EVENT),
        ("/drop_report", _DROP_REPORT),
    )
}

#: The topics in the order they are registered in a file.
TOPICS: tuple[str, ...] = tuple(TOPIC_SCHEMAS)
