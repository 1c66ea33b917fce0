"""Wire contracts shared by the daemon, the SITL and the mission client.

The bottom layer of the project: ``sitl`` and ``mission`` import from here (and from
:mod:`companion.errors`) only, never from the daemon. One concept per module:

- :mod:`companion.wire.frames`: quaternion ↔ Euler, mocap (z up) ↔ NED.
- :mod:`companion.wire.mission`: the mission API's JSON requests, replies and codes.
- :mod:`companion.wire.pose`: the versioned binary mocap record.
- :mod:`companion.wire.signing`: request signing (canonical JSON, HMAC, the token file).
- :mod:`companion.wire.session`: zenoh sessions on explicit endpoints, scouting off.
"""

from companion.wire.frames import (
    Euler,
    Quaternion,
    euler_from_quat,
    mocap_to_ned,
    ned_to_mocap,
    pose_to_ned,
    quat_from_euler,
)
from companion.wire.mission import (
    API_VERSION,
    COMMANDS,
    MAX_REQUEST_BYTES,
    REPLY_MODELS,
    REQUEST_MODELS,
    ActuationMode,
    DobSetting,
    DropReport,
    DropRequest,
    GotoRequest,
    LandRequest,
    Reply,
    ReplyCode,
    Request,
    RequestRefusedError,
    StatusReply,
    StatusRequest,
    TakeoffRequest,
    aborted,
    decode_body,
    refuse,
    validate_request,
)
from companion.wire.pose import (
    POSE_FLAG_VALID,
    POSE_MAGIC,
    POSE_RECORD_SIZE_B,
    POSE_SCHEMA_VERSION,
    MalformedPoseError,
    Pose,
    decode_pose,
    encode_pose,
)
from companion.wire.session import DEFAULT_SITL_ZENOH_ENDPOINT, open_session, session_config
from companion.wire.signing import (
    AUTH_FIELD,
    MIN_TOKEN_BYTES,
    Secret,
    TokenFileError,
    canonical_json,
    load_secret,
    load_token,
    request_mac,
    sign_request,
)

__all__ = [
    "API_VERSION",
    "AUTH_FIELD",
    "COMMANDS",
    "DEFAULT_SITL_ZENOH_ENDPOINT",
    "MAX_REQUEST_BYTES",
    "MIN_TOKEN_BYTES",
    "POSE_FLAG_VALID",
    "POSE_MAGIC",
    "POSE_RECORD_SIZE_B",
    "POSE_SCHEMA_VERSION",
    "REPLY_MODELS",
    "REQUEST_MODELS",
    "ActuationMode",
    "DobSetting",
    "DropReport",
    "DropRequest",
    "Euler",
    "GotoRequest",
    "LandRequest",
    "MalformedPoseError",
    "Pose",
    "Quaternion",
    "Reply",
    "ReplyCode",
    "Request",
    "RequestRefusedError",
    "Secret",
    "StatusReply",
    "StatusRequest",
    "TakeoffRequest",
    "TokenFileError",
    "aborted",
    "canonical_json",
    "decode_body",
    "decode_pose",
    "encode_pose",
    "euler_from_quat",
    "load_secret",
    "load_token",
    "mocap_to_ned",
    "ned_to_mocap",
    "open_session",
    "pose_to_ned",
    "quat_from_euler",
    "refuse",
    "request_mac",
    "session_config",
    "sign_request",
    "validate_request",
]
