"""The SITL's mocap attack faults (sitl.faults): a forged pose and a second publisher."""

from __future__ import annotations

from companion.wire.pose import Pose
from sitl.faults import FaultInjector

POSE = Pose(seq=41, t_us=1_000_000, x_m=0.1, y_m=0.2, z_m=1.0)


def test_forged_pose_follows_the_next_poses_once() -> None:
    """forged_pose: the next ``count`` real poses each get one forged copy (sender time and z
    moved, seq offset), then none."""
    faults = FaultInjector(seed=0)
    reply = faults.apply_json(b'{"fault": "forged_pose", "count": 2, "dz_m": 5.0}', now_s=0.0)
    assert reply["accepted"], reply
    first = faults.extra_poses(POSE, now_s=0.1)
    assert len(first) == 1
    (f,) = first
    assert (f.seq, f.t_us, f.z_m, f.x_m) == (1_000_041, 3_601_000_000, 6.0, 0.1)
    assert len(faults.extra_poses(POSE, now_s=0.2)) == 1
    assert faults.extra_poses(POSE, now_s=0.3) == []


def test_second_publisher_for_its_duration() -> None:
    """second_publisher: each real pose is copied with its own counter and a later stamp,
    for ``duration_s``; ``clear`` ends it; bad fields are refused."""
    faults = FaultInjector(seed=0)
    assert faults.apply_json(b'{"fault": "second_publisher", "duration_s": 1.0}', now_s=0.0)[
        "accepted"
    ]
    (copy,) = faults.extra_poses(POSE, now_s=0.5)
    assert (copy.seq, copy.t_us, copy.z_m) == (1_000_041, 1_005_000, 1.0)
    assert faults.extra_poses(POSE, now_s=1.5) == []
    faults.apply_json(b'{"fault": "second_publisher", "duration_s": 1.0}', now_s=2.0)
    faults.apply_json(b'{"fault": "clear"}', now_s=2.1)
    assert faults.extra_poses(POSE, now_s=2.2) == []
    bad = faults.apply_json(b'{"fault": "forged_pose", "count": 0}', now_s=0.0)
    assert not bad["accepted"]
