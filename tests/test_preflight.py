"""The preflight rules: each one passes a correct autopilot and names the parameter to fix."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from companion.config import CompanionConfig
from companion.daemon.preflight import (
    Finding,
    Severity,
    check_connect,
    check_offboard_entry,
    format_findings,
    has_errors,
    required_params,
)

PX4_OK: dict[str, float] = {
    "EKF2_EV_CTRL": 11,
    "EKF2_HGT_REF": 3,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,
    "PD_GRIPPER_TYPE": 0,
    "PD_GRIPPER_TO": 1.0,
}
AP_OK: dict[str, float] = {
    "GUID_OPTIONS": 8,
    "GUID_TIMEOUT": 1.0,
    "VISO_TYPE": 1,
    "EK3_SRC1_POSXY": 6,
    "EK3_SRC1_POSZ": 6,
    "GRIP_ENABLE": 1,
    "SERVO9_FUNCTION": 0,
}


def _cfg(**sections: dict[str, Any]) -> CompanionConfig:
    return CompanionConfig.model_validate(sections)


def _servo_cfg() -> CompanionConfig:
    return _cfg(payload={"release": {"method": "servo", "servo_instance": 9}})


def _px4(params: dict[str, float], cfg: CompanionConfig | None = None) -> list[Finding]:
    return check_connect(autopilot="px4", params=params, config=cfg or CompanionConfig())


def _ap(params: dict[str, float], cfg: CompanionConfig | None = None) -> list[Finding]:
    return check_connect(autopilot="ardupilot", params=params, config=cfg or CompanionConfig())


def _only(findings: list[Finding], severity: Severity) -> Finding:
    picked = [f for f in findings if f.severity is severity]
    assert len(picked) == 1, format_findings(findings)
    return picked[0]


def _about(findings: list[Finding], parameter: str) -> list[Finding]:
    return [f for f in findings if f.parameter == parameter]


# ------------------------------------------------------------------------------- PX4
def test_px4_correct_setup_has_no_error_or_warning() -> None:
    """A correctly set PX4 gives only the offboard-loss action as information."""
    found = _px4(PX4_OK)
    assert [(f.severity, f.parameter) for f in found] == [(Severity.INFO, "COM_OBL_RC_ACT")]
    assert "hold mode" in found[0].message


def test_px4_ev_ctrl_zero_is_an_error_naming_the_value_to_set() -> None:
    """EKF2_EV_CTRL = 0 while forwarding vision: error that says to set 11."""
    f = _only(_px4({**PX4_OK, "EKF2_EV_CTRL": 0}), Severity.ERROR)
    assert (f.parameter, f.value) == ("EKF2_EV_CTRL", 0)
    assert "Set EKF2_EV_CTRL to 11" in f.message


def test_px4_ev_ctrl_missing_is_an_error() -> None:
    """An unreadable EKF2_EV_CTRL is an error (the estimator may ignore vision)."""
    params = {k: v for k, v in PX4_OK.items() if k != "EKF2_EV_CTRL"}
    f = _only(_px4(params), Severity.ERROR)
    assert f.parameter == "EKF2_EV_CTRL"
    assert f.value is None
    assert "cannot read EKF2_EV_CTRL" in f.message


def test_px4_ev_ctrl_without_vertical_bit_warns() -> None:
    """EKF2_EV_CTRL = 9 (horizontal + yaw) warns that the altitude is not fused."""
    f = _only(_px4({**PX4_OK, "EKF2_EV_CTRL": 9}), Severity.WARNING)
    assert f.parameter == "EKF2_EV_CTRL"
    assert "vertical position" in f.message
    assert "EKF2_EV_CTRL = 11" in f.message


def test_px4_hgt_ref_not_vision_warns() -> None:
    """EKF2_HGT_REF = 0 (baro) with vision fused: warning recommending 3."""
    f = _only(_px4({**PX4_OK, "EKF2_HGT_REF": 0}), Severity.WARNING)
    assert (f.parameter, f.value) == ("EKF2_HGT_REF", 0)
    assert "Set EKF2_HGT_REF to 3" in f.message
    assert not has_errors(_px4({**PX4_OK, "EKF2_HGT_REF": 0}))


def test_px4_vision_not_forwarded_but_ev_ctrl_set_warns() -> None:
    """mocap.forward_vision false: EKF2_EV_CTRL ≠ 0 is a warning, EKF2_EV_CTRL = 0 is fine."""
    cfg = _cfg(mocap={"forward_vision": False})
    f = _only(_px4(PX4_OK, cfg), Severity.WARNING)
    assert f.parameter == "EKF2_EV_CTRL"
    assert not _about(_px4({**PX4_OK, "EKF2_EV_CTRL": 0}, cfg), "EKF2_EV_CTRL")


@pytest.mark.parametrize(("loss_t_s", "error"), [(1.0, False), (1.2, False), (1.21, True),
                                                 (10.0, True), (math.nan, True)])
def test_px4_offboard_loss_timeout_bound(loss_t_s: float, error: bool) -> None:
    """COM_OF_LOSS_T ≤ stale timeout (0.2 s) + margin (1.0 s) passes; above is an error."""
    found = _about(_px4({**PX4_OK, "COM_OF_LOSS_T": loss_t_s}), "COM_OF_LOSS_T")
    assert bool(found) is error
    if error:
        assert found[0].severity is Severity.ERROR
        assert "Set COM_OF_LOSS_T to at most 1.2 s" in found[0].message


def test_px4_offboard_loss_timeout_follows_the_config() -> None:
    """The bound moves with failsafe.stale_mocap_timeout_s and offboard_loss_margin_s."""
    cfg = _cfg(failsafe={"stale_mocap_timeout_s": 0.5, "offboard_loss_margin_s": 0.2})
    assert _about(_px4({**PX4_OK, "COM_OF_LOSS_T": 0.7}, cfg), "COM_OF_LOSS_T") == []
    f = _about(_px4(PX4_OK, cfg), "COM_OF_LOSS_T")[0]
    assert f.expected == "≤ 0.7 s"


def test_px4_offboard_loss_timeout_missing_is_an_error() -> None:
    """No COM_OF_LOSS_T read: error."""
    params = {k: v for k, v in PX4_OK.items() if k != "COM_OF_LOSS_T"}
    assert _only(_px4(params), Severity.ERROR).parameter == "COM_OF_LOSS_T"


@pytest.mark.parametrize(("action", "severity"), [(0, Severity.INFO), (4, Severity.INFO),
                                                  (5, Severity.INFO), (1, Severity.WARNING),
                                                  (3, Severity.WARNING), (7, Severity.WARNING),
                                                  (42, Severity.WARNING)])
def test_px4_offboard_loss_action_noted(action: int, severity: Severity) -> None:
    """COM_OBL_RC_ACT is always reported; return, terminate, disarm and unknown warn."""
    (f,) = _about(_px4({**PX4_OK, "COM_OBL_RC_ACT": action}), "COM_OBL_RC_ACT")
    assert f.severity is severity
    if severity is Severity.WARNING:
        assert "Set COM_OBL_RC_ACT to 5 (hold)" in f.message


def test_px4_gripper_disabled_is_an_error() -> None:
    """Gripper release with PD_GRIPPER_TYPE = -1 (undefined): error naming PD_GRIPPER_TYPE = 0."""
    f = _only(_px4({**PX4_OK, "PD_GRIPPER_TYPE": -1}), Severity.ERROR)
    assert (f.parameter, f.value) == ("PD_GRIPPER_TYPE", -1)
    assert "Set PD_GRIPPER_TYPE to 0" in f.message


def test_px4_gripper_not_needed_for_actuator_release() -> None:
    """Actuator release: PD_GRIPPER_TYPE is neither read nor checked."""
    cfg = _cfg(payload={"release": {"method": "actuator"}})
    assert not has_errors(_px4({**PX4_OK, "PD_GRIPPER_TYPE": -1}, cfg))
    assert "PD_GRIPPER_TYPE" not in {s.name for s in required_params("px4", cfg)}


def test_px4_gripper_timeout_longer_than_ack_wait_warns() -> None:
    """PD_GRIPPER_TO ≥ payload.release.ack_timeout_s (3 s): warning."""
    f = _only(_px4({**PX4_OK, "PD_GRIPPER_TO": 3.0}), Severity.WARNING)
    assert f.parameter == "PD_GRIPPER_TO"


def test_px4_servo_release_is_an_error() -> None:
    """PX4 has no DO_SET_SERVO handler: the servo method is refused."""
    f = _only(_px4(PX4_OK, _servo_cfg()), Severity.ERROR)
    assert f.parameter == "payload.release.method"


# ------------------------------------------------------------------------- ArduPilot
def test_ardupilot_correct_setup_has_no_findings() -> None:
    """A correctly set ArduPilot gives no findings (gripper and servo configs alike)."""
    assert _ap(AP_OK) == []
    assert _ap(AP_OK, _servo_cfg()) == []


def test_ardupilot_thrust_bit_missing_is_an_error() -> None:
    """Thrust mode with GUID_OPTIONS bit 3 clear: error giving the value with the bit."""
    f = _only(_ap({**AP_OK, "GUID_OPTIONS": 1}), Severity.ERROR)
    assert (f.parameter, f.value) == ("GUID_OPTIONS", 1)
    assert "GUID_OPTIONS = 9" in f.message


def test_ardupilot_guided_checks_only_in_thrust_mode() -> None:
    """Position mode: neither GUID_OPTIONS nor GUID_TIMEOUT matters (nor is read)."""
    cfg = _cfg(control={"mode": "position"})
    assert _ap({**AP_OK, "GUID_OPTIONS": 0, "GUID_TIMEOUT": 5.0}, cfg) == []
    names = {s.name for s in required_params("ardupilot", cfg)}
    assert not names & {"GUID_OPTIONS", "GUID_TIMEOUT"}


def test_ardupilot_guided_timeout_too_long_is_an_error() -> None:
    """GUID_TIMEOUT = 3 s (the default) exceeds 0.2 s + 1.0 s: error."""
    f = _only(_ap({**AP_OK, "GUID_TIMEOUT": 3.0}), Severity.ERROR)
    assert f.parameter == "GUID_TIMEOUT"
    assert "at most 1.2 s" in f.message


def test_ardupilot_viso_type_none_is_an_error() -> None:
    """VISO_TYPE = 0 while forwarding vision: error naming VISO_TYPE = 1."""
    f = _only(_ap({**AP_OK, "VISO_TYPE": 0}), Severity.ERROR)
    assert "Set VISO_TYPE to 1" in f.message


def test_ardupilot_ek3_sources_not_external_nav_warn() -> None:
    """EK3_SRC1_POSZ = 1 (baro) and POSXY = 3 (GPS): one warning each."""
    found = _ap({**AP_OK, "EK3_SRC1_POSZ": 1, "EK3_SRC1_POSXY": 3})
    assert sorted(f.parameter for f in found) == ["EK3_SRC1_POSXY", "EK3_SRC1_POSZ"]
    assert all(f.severity is Severity.WARNING for f in found)
    assert not _ap({**AP_OK, "VISO_TYPE": 0, "EK3_SRC1_POSZ": 1},
                   _cfg(mocap={"forward_vision": False}))


@pytest.mark.parametrize(("function", "severity"), [(0, None), (28, None), (1, Severity.WARNING),
                                                    (51, Severity.WARNING), (33, Severity.ERROR),
                                                    (94, Severity.ERROR)])
def test_ardupilot_servo_function(function: int, severity: Severity | None) -> None:
    """SERVO9_FUNCTION: free passes, RC pass-through warns, a motor or script output errs."""
    found = _about(_ap({**AP_OK, "SERVO9_FUNCTION": function}, _servo_cfg()), "SERVO9_FUNCTION")
    assert [f.severity for f in found] == ([] if severity is None else [severity])


def test_ardupilot_servo_instance_is_the_configured_one() -> None:
    """The servo rule reads SERVO<payload.release.servo_instance>_FUNCTION."""
    cfg = _cfg(payload={"release": {"method": "servo", "servo_instance": 11}})
    assert "SERVO11_FUNCTION" in {s.name for s in required_params("ardupilot", cfg)}
    f = _only(_ap(AP_OK, cfg), Severity.ERROR)
    assert (f.parameter, f.value) == ("SERVO11_FUNCTION", None)


def test_ardupilot_gripper_disabled_is_an_error() -> None:
    """Gripper release with GRIP_ENABLE = 0: error."""
    f = _only(_ap({**AP_OK, "GRIP_ENABLE": 0}), Severity.ERROR)
    assert "Set GRIP_ENABLE to 1" in f.message


# ------------------------------------------------------------------------- common
def test_unknown_autopilot_is_an_error() -> None:
    """An autopilot that is neither PX4 nor ArduPilot cannot be checked: error."""
    found = check_connect(autopilot="unknown", params={}, config=CompanionConfig())
    assert has_errors(found)


def test_required_params_cover_what_the_rules_read() -> None:
    """Every parameter a rule names is in required_params (else the link never reads it)."""
    for kind, ok, cfg in (("px4", PX4_OK, CompanionConfig()), ("ardupilot", AP_OK, None),
                          ("ardupilot", AP_OK, _servo_cfg())):
        cfg = cfg or CompanionConfig()
        names = {s.name for s in required_params(kind, cfg)}
        found = check_connect(autopilot=kind, params={}, config=cfg)
        assert {f.parameter for f in found} <= names, kind
        assert names <= set(ok) | {"SERVO9_FUNCTION"}


def test_findings_are_json_and_errors_come_first() -> None:
    """to_json is JSON-serialisable (NaN → null) and errors sort before warnings and info."""
    found = _px4({**PX4_OK, "EKF2_HGT_REF": 0, "COM_OF_LOSS_T": math.nan})
    assert [f.severity for f in found] == [Severity.ERROR, Severity.WARNING, Severity.INFO]
    doc = json.loads(json.dumps([f.to_json() for f in found], allow_nan=False))
    assert doc[0] == {"severity": "error", "parameter": "COM_OF_LOSS_T", "value": None,
                      "expected": "≤ 1.2 s", "message": found[0].message}


# ------------------------------------------------------------------- offboard entry
@pytest.mark.parametrize(("mocap_z_m", "ap_z_ned_m", "refused"), [
    (1.00, -1.00, False), (1.00, -0.91, False), (1.00, -1.09, False),
    (1.00, -0.85, True), (1.00, -1.15, True), (0.05, 0.0, False), (0.05, 0.20, True),
])
def test_offboard_entry_altitude_difference(mocap_z_m: float, ap_z_ned_m: float,
                                            refused: bool) -> None:
    """|mocap z − autopilot altitude| ≤ 0.1 m passes; beyond it is an error (z up vs NED)."""
    found = check_offboard_entry(mocap_z_m=mocap_z_m, autopilot_z_ned_m=ap_z_ned_m,
                                 config=CompanionConfig())
    assert has_errors(found) is refused
    if refused:
        assert "offboard refused" in found[0].message


def test_offboard_entry_limit_from_config_and_nan() -> None:
    """failsafe.max_mocap_autopilot_dz_m sets the limit; a NaN altitude is refused."""
    cfg = _cfg(failsafe={"max_mocap_autopilot_dz_m": 0.3})
    assert check_offboard_entry(mocap_z_m=1.0, autopilot_z_ned_m=-0.75, config=cfg) == []
    (f,) = check_offboard_entry(mocap_z_m=1.0, autopilot_z_ned_m=math.nan, config=cfg)
    assert f.parameter == "autopilot_z_ned_m"
    (f,) = check_offboard_entry(mocap_z_m=math.nan, autopilot_z_ned_m=-1.0, config=cfg)
    assert f.parameter == "mocap_z_m"
