"""``python -m sitl.px4sih.params [NAME ...]``: PX4 SIH's parameter values, read from PX4.

Starts PX4 (SIH quadrotor X, fresh root file system, the rig's estimator parameters), reads
each parameter over MAVLink (PARAM_REQUEST_READ) and prints one JSON object name → value.
Without names it reads :data:`AIRFRAME_PARAMS`: SIH's airframe (mass, thrust, lag, drag,
arm lengths, inertia) and PX4's multicopter position/attitude controller gains and limits,
and :data:`ESTIMATOR_PARAMS`: what EKF2 and the position controller do with the vision and
the accelerometer, the numbers a model of the vehicle needs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from sitl.process import free_tcp_port
from sitl.px4sih.launcher import PX4_SITL_DIR_ENV, px4_sitl_dir
from sitl.px4sih.rig import Px4SihRig, RigConfig

__all__ = ["AIRFRAME_PARAMS", "ESTIMATOR_PARAMS", "read_params"]

AIRFRAME_PARAMS = (
    "SIH_MASS", "SIH_T_MAX", "SIH_Q_MAX", "SIH_T_TAU", "SIH_KDV", "SIH_KDW",
    "SIH_L_ROLL", "SIH_L_PITCH", "SIH_IXX", "SIH_IYY", "SIH_IZZ",
    "MPC_THR_HOVER", "MPC_USE_HTE", "MPC_THR_MIN", "MPC_THR_MAX", "MPC_THR_XY_MARG",
    "MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC",
    "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX",
    "MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC",
    "MPC_XY_VEL_MAX", "MPC_TILTMAX_AIR", "MPC_TKO_SPEED", "MPC_LAND_SPEED",
    "MPC_JERK_AUTO", "MPC_Z_V_AUTO_UP", "MPC_Z_V_AUTO_DN", "MPC_POS_MODE",
    "HTE_HT_NOISE", "HTE_ACC_GATE", "HTE_HT_ERR_INIT", "HTE_VXY_THR", "HTE_VZ_THR",
    "MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
    "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_YAW_P", "MC_YAWRATE_P",
    "THR_MDL_FAC", "IMU_GYRO_RATEMAX", "IMU_GYRO_CUTOFF", "IMU_DGYRO_CUTOFF",
)  # fmt: skip

ESTIMATOR_PARAMS = (
    "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_EV_DELAY", "EKF2_EV_NOISE_MD", "EKF2_EVP_NOISE",
    "EKF2_ACC_NOISE", "EKF2_ACC_B_NOISE", "EKF2_TAU_POS", "EKF2_TAU_VEL", "EKF2_DELAY_MAX",
    "IMU_ACCEL_CUTOFF", "MPC_VEL_LP", "MPC_VEL_NF_FRQ", "MPC_VELD_LP",
)  # fmt: skip


def read_params(names: Sequence[str], *, sitl_dir: Path, instance: int = 0) -> dict[str, float]:
    """Start PX4, read ``names``, stop it; name → value (NaN for a parameter PX4 lacks)."""
    with tempfile.TemporaryDirectory(prefix="px4sih-params-") as tmp:
        rig = Px4SihRig(
            RigConfig(
                sitl_dir=sitl_dir,
                rootfs=Path(tmp) / "rootfs",
                instance=instance,
                zenoh_listen=f"tcp/127.0.0.1:{free_tcp_port()}",
            )
        )
        out: dict[str, float] = {}
        try:
            rig.start()
            for name in names:
                try:
                    out[name] = rig.ground.param_get(name, timeout_s=2.0)
                except TimeoutError:
                    out[name] = float("nan")
        finally:
            rig.close()
        return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.px4sih.params", description=__doc__)
    n_default = len(AIRFRAME_PARAMS) + len(ESTIMATOR_PARAMS)
    p.add_argument("names", nargs="*", help=f"parameters (default: {n_default})")
    p.add_argument("--instance", type=int, default=0)
    args = p.parse_args(argv)
    sitl_dir = px4_sitl_dir()
    if sitl_dir is None:
        print(f"{PX4_SITL_DIR_ENV} must name a PX4 SITL build (bin/px4)", file=sys.stderr)
        return 2
    names = [n.upper() for n in args.names] or [*AIRFRAME_PARAMS, *ESTIMATOR_PARAMS]
    values = read_params(names, sitl_dir=sitl_dir, instance=args.instance)
    print(json.dumps({k: round(v, 6) for k, v in values.items()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
