"""Wire contracts shared by the daemon, the SITL and the mission client.

The bottom layer of the project: ``sitl`` and ``mission`` import from here (and from
:mod:`companion.errors`) only, never from the daemon. One concept per module:

- :mod:`companion.wire.pose`: the versioned binary mocap record.
"""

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

__all__ = [
    "POSE_FLAG_VALID",
    "POSE_MAGIC",
    "POSE_RECORD_SIZE_B",
    "POSE_SCHEMA_VERSION",
    "MalformedPoseError",
    "Pose",
    "decode_pose",
    "encode_pose",
]
