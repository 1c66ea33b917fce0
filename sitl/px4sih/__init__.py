"""PX4 SITL with its SIH simulator as the vehicle of the project's tests and experiment.

Opt-in: it needs a PX4 v1.16 SITL build named by ``PX4_SITL_DIR`` (the
``build/px4_sitl_default`` directory, with ``bin/px4`` and ``etc``); CI does not build PX4,
and everything here skips or refuses without it. Nothing of the daemon changes: it connects
to the rig exactly as to ``python -m sitl`` (``udpin://`` MAVLink, zenoh mocap poses).

- ``python -m sitl.px4sih``: the rig (:mod:`sitl.px4sih.rig`). PX4 headless with a fresh root
  file system and ``PX4_PARAM_<NAME>`` parameters; mocap poses from SIH's ground truth
  (HIL_STATE_QUATERNION at 250 Hz asked, ~245 Hz got) at 100 Hz with noise and latency; the
  built-in SITL's faults (``mocap_dropout``, ``malformed_poses`` on the poses;
  ``mavlink_loss``, ``mavlink_latency``, ``link_cut`` on the API link); the payload.
- Payload: SIH has no payload, so the rig emulates it by SIH's mass, ``SIH_MASS`` = vehicle
  + payload at start. The release is the daemon's own command: a MAVLink UDP proxy between the
  daemon and PX4's API link forwards everything unchanged, and when it sees DO_GRIPPER
  (release), DO_SET_SERVO (the release servo, PWM ≥ 1500) or DO_SET_ACTUATOR (value > 0.5),
  the rig sends PARAM_SET ``SIH_MASS`` = vehicle mass on its own GCS link and checks PX4's
  echo (≈ 3 ms after the command; ``--release-delay-s`` adds a gripper's opening time). PX4
  itself answers the command as on a vehicle (DO_GRIPPER: IN_PROGRESS, ACCEPTED ~1.3 s later).
  The proxy, not PX4's gripper ack, triggers the change because the ack comes 1.3 s late and
  would put the drop far after the daemon's release time stamp.
- Estimator: ``vision`` (default; EKF2 on the VISION_POSITION_ESTIMATE the daemon forwards,
  as in a mocap lab; the rig sets EKF2's origin) or ``gps`` (SIH's airframe as shipped).
- :func:`running_px4_sih` (:mod:`sitl.process`'s pieces) starts it on free loopback ports and
  yields the same :class:`sitl.process.SitlHandle` as :func:`sitl.running_sitl`;
  :func:`wait_px4_ready` waits for PX4's pre-arm checks.
- ``python -m sitl.px4sih.holddrop``: a drop with PX4 alone in Hold (no companion).
- ``python -m sitl.px4sih.params``: SIH's airframe and PX4's controller parameters.
- ``companion experiment --stack px4`` flies the paper's experiment on it; ``pytest -m px4``
  its flight tests (``tests/px4``).

PX4 instance ``i`` uses UDP 14580+i (API), 18570+i (GCS) and MAV_SYS_ID i+1; the rig binds
only free ports (PX4 answers the first local sender), so rigs of different instances can run
at once.
"""

from sitl.px4sih.launcher import PX4_SITL_DIR_ENV, Px4Process, Px4StartError, px4_sitl_dir
from sitl.px4sih.process import query_state, running_px4_sih, wait_px4_ready
from sitl.px4sih.rig import Px4SihRig, RigConfig, estimator_params

__all__ = [
    "PX4_SITL_DIR_ENV",
    "Px4Process",
    "Px4SihRig",
    "Px4StartError",
    "RigConfig",
    "estimator_params",
    "px4_sitl_dir",
    "query_state",
    "running_px4_sih",
    "wait_px4_ready",
]
