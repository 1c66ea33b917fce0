"""The preflight check against ``python -m sitl`` with parameters set wrong on purpose.

Real parts on loopback: the SITL process (``--param NAME=VALUE``), MAVSDK inside
:class:`VehicleLink` reading the parameters at connect, :func:`preflight.check_connect` on
them, and the SITL's mocap poses on zenoh for the offboard-entry check.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from sitl_process import SitlHandle, running_sitl, sitl_zenoh_session

from companion.config import CompanionConfig
from companion.daemon import preflight
from companion.daemon.vehicle_link import VehicleLink
from companion.wire.pose import Pose, decode_pose


def _config(sitl: SitlHandle, **sections: dict[str, Any]) -> CompanionConfig:
    return CompanionConfig.model_validate(
        {"vehicle": {"mavlink_url": sitl.mavsdk_url, "connect_timeout_s": 15.0}, **sections}
    )


async def _connect_findings(cfg: CompanionConfig) -> tuple[dict[str, float],
                                                           list[preflight.Finding]]:
    async with VehicleLink(config=cfg) as link:
        return dict(link.params), link.check_connect()


def _errors_by_parameter(findings: list[preflight.Finding]) -> dict[str, str]:
    return {f.parameter: f.message for f in preflight.errors(findings)}


def test_preflight_px4_sitl_wrong_parameters_are_reported() -> None:
    """EKF2_EV_CTRL=0, PD_GRIPPER_TYPE=-1 and COM_OF_LOSS_T=10 each give an error saying what
    to set; takeoff must be refused."""
    args = ("--param", "EKF2_EV_CTRL=0", "--param", "PD_GRIPPER_TYPE=-1",
            "--param", "COM_OF_LOSS_T=10")
    with running_sitl(autopilot="px4", extra_args=args) as sitl:
        params, found = asyncio.run(_connect_findings(_config(sitl)))
    assert params["EKF2_EV_CTRL"] == 0
    assert params["COM_OF_LOSS_T"] == 10.0
    errors = _errors_by_parameter(found)
    assert set(errors) == {"EKF2_EV_CTRL", "PD_GRIPPER_TYPE", "COM_OF_LOSS_T"}, \
        preflight.format_findings(found)
    assert "Set EKF2_EV_CTRL to 11" in errors["EKF2_EV_CTRL"]
    assert "Set PD_GRIPPER_TYPE to 0" in errors["PD_GRIPPER_TYPE"]
    assert "Set COM_OF_LOSS_T to at most 1.2 s" in errors["COM_OF_LOSS_T"]
    assert preflight.has_errors(found)


def test_preflight_px4_sitl_as_shipped_passes_and_mocap_matches_autopilot_z() -> None:
    """The SITL as shipped passes the connect check, and on the ground its mocap altitude
    agrees with its LOCAL_POSITION_NED within failsafe.max_mocap_autopilot_dz_m."""
    with running_sitl(autopilot="px4") as sitl, sitl_zenoh_session(sitl) as session:
        poses: list[Pose] = []
        sub = session.declare_subscriber(
            sitl.pose_key, lambda sample: poses.append(decode_pose(sample.payload.to_bytes()))
        )
        try:
            cfg = _config(sitl)

            async def run() -> tuple[list[preflight.Finding], list[preflight.Finding]]:
                async with VehicleLink(config=cfg) as link:
                    deadline = time.monotonic() + 5.0
                    while not poses or link.state.t_s == 0.0:
                        assert time.monotonic() < deadline, "no pose or no local position"
                        await asyncio.sleep(0.05)
                    assert link.autopilot_z_ned_m() == link.state.z_ned_m  # fresh
                    entry = preflight.check_offboard_entry(
                        mocap_z_m=poses[-1].z_m, autopilot_z_ned_m=link.autopilot_z_ned_m(),
                        config=cfg,
                    )
                    # The same check with the autopilot's altitude 0.3 m off is refused.
                    off = preflight.check_offboard_entry(
                        mocap_z_m=poses[-1].z_m + 0.3, autopilot_z_ned_m=link.state.z_ned_m,
                        config=cfg,
                    )
                    return link.check_connect() + entry, off

            found, off = asyncio.run(run())
        finally:
            sub.undeclare()
    assert not preflight.has_errors(found), preflight.format_findings(found)
    assert [f.parameter for f in found] == ["COM_OBL_RC_ACT"]  # the info on the loss action
    assert preflight.has_errors(off)


def test_preflight_ardupilot_sitl_wrong_parameters_are_reported() -> None:
    """ArduPilot with the servo release: VISO_TYPE=0, GUID_TIMEOUT=3 and the release output
    used by a motor (SERVO9_FUNCTION=33) each give an error."""
    args = ("--param", "VISO_TYPE=0", "--param", "GUID_TIMEOUT=3",
            "--param", "SERVO9_FUNCTION=33")
    with running_sitl(autopilot="ardupilot", extra_args=args) as sitl:
        cfg = _config(sitl, payload={"release": {"method": "servo", "servo_instance": 9}})
        params, found = asyncio.run(_connect_findings(cfg))
    assert params["GUID_OPTIONS"] == 8  # set by the link for thrust mode, then read back
    errors = _errors_by_parameter(found)
    assert set(errors) == {"VISO_TYPE", "GUID_TIMEOUT", "SERVO9_FUNCTION"}, \
        preflight.format_findings(found)
    assert "Set VISO_TYPE to 1" in errors["VISO_TYPE"]
    assert "Set SERVO9_FUNCTION to 0" in errors["SERVO9_FUNCTION"]
