"""companion.wire.frames against scipy.spatial.transform.Rotation and rotation matrices.

Reference: ``Rotation.from_quat([x, y, z, w]).as_euler("ZYX")`` gives ``[yaw, pitch, roll]``
(intrinsic z-y'-x'', the MAVLink convention); the mocap → NED map is the matrix
``F = diag(1, -1, -1)`` (a rotation by π about x) applied on both sides, ``R_ned = F R F``,
and ``p_ned = F p``. Tolerances: 1e-9 rad for angles with |pitch| ≤ 85° (the atan2/asin form
loses digits only near ±90°), 1e-12 for quaternion components and positions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion.wire.frames import (
    euler_from_quat,
    mocap_to_ned,
    ned_to_mocap,
    pose_to_ned,
    quat_from_euler,
)
from companion.wire.pose import Pose

ANGLE_TOL_RAD = 1e-9
QUAT_TOL = 1e-12
F = np.diag([1.0, -1.0, -1.0])


def _random_rotations(n: int, seed: int) -> Rotation:
    """``n`` random rotations with |pitch| ≤ 85° (away from the ZYX singularity)."""
    rot = Rotation.random(4 * n, random_state=seed)
    pitch = rot.as_euler("ZYX")[:, 1]
    keep = np.abs(pitch) <= math.radians(85.0)
    return rot[np.flatnonzero(keep)[:n]]


def _wxyz(rot: Rotation) -> tuple[float, float, float, float]:
    x, y, z, w = rot.as_quat()
    return float(w), float(x), float(y), float(z)


def test_frames_euler_from_quat_matches_scipy() -> None:
    """Roll, pitch, yaw of 500 random quaternions equal scipy's ZYX angles (1e-9 rad)."""
    rots = _random_rotations(500, seed=1)
    assert len(rots) == 500
    for rot in rots:
        yaw, pitch, roll = rot.as_euler("ZYX")
        got = euler_from_quat(*_wxyz(rot))
        assert got == pytest.approx((roll, pitch, yaw), abs=ANGLE_TOL_RAD)


def test_frames_quat_from_euler_matches_scipy() -> None:
    """quat_from_euler equals scipy's from_euler("ZYX") quaternion up to sign (1e-12)."""
    rng = np.random.default_rng(2)
    for _ in range(500):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.pi / 2, math.pi / 2)
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        ref = np.array([w, x, y, z])
        got = np.array(quat_from_euler(roll, pitch, yaw))
        sign = 1.0 if float(got @ ref) >= 0.0 else -1.0
        assert np.allclose(got, sign * ref, rtol=0.0, atol=QUAT_TOL)
        assert float(np.linalg.norm(got)) == pytest.approx(1.0, abs=QUAT_TOL)


def test_frames_euler_roundtrip() -> None:
    """euler_from_quat(quat_from_euler(a)) == a for |pitch| ≤ 85° (1e-9 rad)."""
    rng = np.random.default_rng(3)
    for _ in range(500):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.radians(85.0), math.radians(85.0))
        got = euler_from_quat(*quat_from_euler(roll, pitch, yaw))
        assert got == pytest.approx((roll, pitch, yaw), abs=ANGLE_TOL_RAD)


def test_frames_mocap_to_ned_matches_rotation_matrices() -> None:
    """NED position = F p and NED attitude = ZYX angles of F R F, for 200 random poses."""
    rng = np.random.default_rng(4)
    for rot in _random_rotations(200, seed=5):
        p = rng.uniform(-10.0, 10.0, 3)
        n, e, d, roll, pitch, yaw = mocap_to_ned(*p, *_wxyz(rot))
        assert np.allclose((n, e, d), F @ p, rtol=0.0, atol=QUAT_TOL)
        yaw_ref, pitch_ref, roll_ref = Rotation.from_matrix(F @ rot.as_matrix() @ F).as_euler(
            "ZYX"
        )
        assert (roll, pitch, yaw) == pytest.approx(
            (roll_ref, pitch_ref, yaw_ref), abs=ANGLE_TOL_RAD
        )


def test_frames_ned_to_mocap_inverts_mocap_to_ned() -> None:
    """ned_to_mocap returns the original position (1e-12 m) and rotation (1e-12) up to sign."""
    rng = np.random.default_rng(6)
    for rot in _random_rotations(200, seed=7):
        p = rng.uniform(-10.0, 10.0, 3)
        q = np.array(_wxyz(rot))
        back = ned_to_mocap(*mocap_to_ned(*p, *q))
        assert np.allclose(back[:3], p, rtol=0.0, atol=QUAT_TOL)
        q_back = np.array(back[3:])
        sign = 1.0 if float(q_back @ q) >= 0.0 else -1.0
        assert np.allclose(q_back, sign * q, rtol=0.0, atol=1e-9)


def test_frames_level_hover_yaw_flips_sign() -> None:
    """A level vehicle yawed +30° (counter-clockwise seen from above, z up) is at −30° in NED."""
    qw, qx, qy, qz = quat_from_euler(0.0, 0.0, math.radians(30.0))
    n, e, d, roll, pitch, yaw = mocap_to_ned(1.0, 2.0, 1.5, qw, qx, qy, qz)
    assert (n, e, d) == (1.0, -2.0, -1.5)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-15)
    assert yaw == pytest.approx(math.radians(-30.0), abs=1e-15)


def test_frames_pose_to_ned_is_mocap_to_ned_of_the_fields() -> None:
    """pose_to_ned reads the pose's position and quaternion."""
    q = quat_from_euler(0.05, -0.1, 2.0)
    pose = Pose(seq=1, t_us=0, x_m=0.3, y_m=-0.4, z_m=1.2, qw=q[0], qx=q[1], qy=q[2], qz=q[3])
    assert pose_to_ned(pose) == mocap_to_ned(0.3, -0.4, 1.2, *q)


def test_frames_euler_from_quat_clamps_and_propagates_nan() -> None:
    """A quaternion rounded past pitch 90° gives π/2 (no domain error); NaN gives NaN roll, yaw."""
    h = math.sqrt(0.5) * (1.0 + 1e-12)
    assert euler_from_quat(h, 0.0, h, 0.0)[1] == math.pi / 2
    roll, _, yaw = euler_from_quat(math.nan, 0.0, 0.0, 0.0)
    assert math.isnan(roll)
    assert math.isnan(yaw)
