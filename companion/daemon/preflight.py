"""Preflight checks of the autopilot's configuration against the daemon's.

Pure functions: they take the autopilot kind (``"px4"`` or ``"ardupilot"``), the parameter
values read from the autopilot (name → value; a name that could not be read is absent) and
the daemon's :class:`~companion.config.CompanionConfig`, and return a list of
:class:`Finding`. Nothing here talks to the vehicle; :class:`~companion.daemon.vehicle_link.
VehicleLink` reads the parameters named by :func:`required_params` at connect.

- :func:`check_connect`: once after connecting. An ``error`` means the vehicle must not take
  off or enter offboard under the daemon; ``warning`` and ``info`` are logged and shown.
- :func:`check_offboard_entry`: right before offboard entry, the mocap altitude against the
  autopilot's own altitude estimate.

Each finding's message says what to set. What the rules check and why is in
``docs/deployment.md`` (the autopilot side).

>>> from companion.config import CompanionConfig
>>> cfg = CompanionConfig()
>>> ok = {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5,
...       "PD_GRIPPER_TYPE": 0, "PD_GRIPPER_TO": 1.0}
>>> [f.severity.value for f in check_connect(autopilot="px4", params=ok, config=cfg)]
['info']
>>> bad = dict(ok, EKF2_EV_CTRL=0)
>>> has_errors(check_connect(autopilot="px4", params=bad, config=cfg))
True
>>> check_offboard_entry(mocap_z_m=1.0, autopilot_z_ned_m=-0.97, config=cfg)
[]
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal

from companion.config import CompanionConfig
from companion.wire.mission import ActuationMode

__all__ = [
    "Finding",
    "ParamSpec",
    "PreflightContext",
    "Severity",
    "check_connect",
    "check_offboard_entry",
    "errors",
    "format_findings",
    "has_errors",
    "required_params",
]

AutopilotKind = Literal["px4", "ardupilot"]

# PX4 EKF2_EV_CTRL bits (params_external_vision.yaml).
EV_CTRL_HPOS = 1
EV_CTRL_VPOS = 2
EV_CTRL_YAW = 8
EKF2_HGT_REF_VISION = 3
# ArduPilot
GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not climb rate
VISO_TYPE_NONE = 0
EK3_SRC_EXTERNAL_NAV = 6
# SERVOn_FUNCTION values on which ArduPilot's DO_SET_SERVO acts (AP_ServoRelayEvents):
# 0 disabled, 1 RC pass-through, 22/23 sprayer, 28 gripper, 51..66 RCIN1..RCIN16.
_SERVO_FREE = 0
_SERVO_RC_PASSTHRU = frozenset({1, *range(51, 67)})
_SERVO_SET_SERVO_OK = frozenset({_SERVO_FREE, 22, 23, 28}) | _SERVO_RC_PASSTHRU

#: COM_OBL_RC_ACT values (commander_params.c) and whether they suit a mocap flight.
_PX4_OFFBOARD_LOSS_ACTIONS: dict[int, tuple[str, bool]] = {
    0: ("position mode", True),
    1: ("altitude mode (needs a pilot on the sticks)", False),
    2: ("stabilized mode (needs a pilot on the sticks)", False),
    3: ("return mode (climbs to RTL_RETURN_ALT and flies home)", False),
    4: ("land mode", True),
    5: ("hold mode", True),
    6: ("terminate (motors off in the air)", False),
    7: ("disarm (motors off in the air)", False),
}


class Severity(StrEnum):
    """How a finding is acted on: ``error`` refuses takeoff and offboard; the others are
    logged and shown in ``status``."""

    ERROR = "error"
    WARNING = "warning"
    INFO = "info"


@dataclass(frozen=True, slots=True)
class Finding:
    """One result of a check.

    ``parameter`` is the autopilot parameter (or the quantity, e.g. ``mocap_z_m``) the
    finding is about, ``value`` what was read (``None``: could not be read), ``expected`` the
    acceptable values in words, ``message`` what is wrong and what to set.
    """

    severity: Severity
    parameter: str
    value: float | None
    expected: str
    message: str

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (for ``status`` and the flight log); NaN becomes ``None``."""
        value = self.value if self.value is not None and math.isfinite(self.value) else None
        return {
            "severity": self.severity.value,
            "parameter": self.parameter,
            "value": value,
            "expected": self.expected,
            "message": self.message,
        }


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """An autopilot parameter a check needs: its name and whether MAVLink types it INT32."""

    name: str
    is_int: bool


@dataclass(frozen=True, slots=True)
class PreflightContext:
    """The parts of the daemon's config the connect checks depend on (seconds, metres)."""

    mode: ActuationMode
    release_method: Literal["gripper", "actuator", "servo"]
    servo_instance: int
    release_ack_timeout_s: float
    stale_mocap_timeout_s: float
    offboard_loss_margin_s: float
    forward_vision: bool

    @classmethod
    def from_config(cls, config: CompanionConfig) -> PreflightContext:
        rel, fs = config.payload.release, config.failsafe
        return cls(
            mode=config.control.mode,
            release_method=rel.method,
            servo_instance=rel.servo_instance,
            release_ack_timeout_s=rel.ack_timeout_s,
            stale_mocap_timeout_s=fs.stale_mocap_timeout_s,
            offboard_loss_margin_s=fs.offboard_loss_margin_s,
            forward_vision=config.mocap.forward_vision,
        )

    @property
    def max_offboard_loss_s(self) -> float:
        """The longest acceptable autopilot offboard-loss timeout, seconds."""
        return self.stale_mocap_timeout_s + self.offboard_loss_margin_s


Params = Mapping[str, float]
_Rule = Callable[[PreflightContext, Params], list[Finding]]


def _missing(name: str, expected: str, why: str, severity: Severity = Severity.ERROR) -> Finding:
    return Finding(
        severity,
        name,
        None,
        expected,
        f"cannot read {name} from the autopilot ({why}); check that the firmware has it and "
        f"set it to {expected}",
    )


def _int(value: float) -> int | None:
    return int(value) if math.isfinite(value) and value == int(value) else None


# ---------------------------------------------------------------------------------- PX4
def _px4_vision(ctx: PreflightContext, p: Params) -> list[Finding]:
    out: list[Finding] = []
    ev = p.get("EKF2_EV_CTRL")
    if not ctx.forward_vision:
        if ev is not None and ev != 0:
            out.append(Finding(
                Severity.WARNING, "EKF2_EV_CTRL", ev, "0 without vision",
                f"EKF2_EV_CTRL = {ev:g} asks EKF2 to fuse vision, but mocap.forward_vision is "
                "false: set EKF2_EV_CTRL to 0 or enable mocap.forward_vision",
            ))
        return out
    if ev is None:
        return [_missing("EKF2_EV_CTRL", "11", "the daemon forwards mocap as vision")]
    bits = _int(ev)
    if bits is None or bits == 0:
        return [Finding(
            Severity.ERROR, "EKF2_EV_CTRL", ev, "≠ 0 (11: position and yaw)",
            f"EKF2_EV_CTRL = {ev:g}: EKF2 ignores the forwarded mocap poses. Set EKF2_EV_CTRL "
            "to 11 (horizontal + vertical position + yaw) or 3 (position only, yaw from the "
            "magnetometer)",
        )]
    for bit, what in ((EV_CTRL_HPOS, "horizontal position"), (EV_CTRL_VPOS, "vertical position")):
        if not bits & bit:
            out.append(Finding(
                Severity.WARNING, "EKF2_EV_CTRL", ev, f"bit {bit.bit_length() - 1} set",
                f"EKF2_EV_CTRL = {bits} does not fuse the mocap {what}: add {bit} "
                f"(EKF2_EV_CTRL = {bits | bit})",
            ))
    hgt = p.get("EKF2_HGT_REF")
    if hgt is None:
        out.append(_missing("EKF2_HGT_REF", "3", "vision height reference", Severity.WARNING))
    elif bits & EV_CTRL_VPOS and hgt != EKF2_HGT_REF_VISION:
        out.append(Finding(
            Severity.WARNING, "EKF2_HGT_REF", hgt, "3 (vision)",
            f"EKF2_HGT_REF = {hgt:g}: EKF2's altitude follows another sensor and drifts from "
            "the mocap altitude the daemon controls. Set EKF2_HGT_REF to 3 (vision) and reboot",
        ))
    return out


def _px4_offboard_loss(ctx: PreflightContext, p: Params) -> list[Finding]:
    limit_s = ctx.max_offboard_loss_s
    expected = f"≤ {limit_s:g} s"
    t = p.get("COM_OF_LOSS_T")
    if t is None:
        return [_missing("COM_OF_LOSS_T", expected, "offboard-loss timeout")]
    if not math.isfinite(t) or t > limit_s:
        return [Finding(
            Severity.ERROR, "COM_OF_LOSS_T", t, expected,
            f"COM_OF_LOSS_T = {t:g} s: if the daemon stops, PX4 flies its last setpoint that "
            f"long. Set COM_OF_LOSS_T to at most {limit_s:g} s (failsafe.stale_mocap_timeout_s "
            "+ failsafe.offboard_loss_margin_s)",
        )]
    return []


def _px4_offboard_loss_action(ctx: PreflightContext, p: Params) -> list[Finding]:
    del ctx
    act = p.get("COM_OBL_RC_ACT")
    expected = "0 (position), 4 (land) or 5 (hold)"
    if act is None:
        return [_missing("COM_OBL_RC_ACT", expected, "offboard-loss action", Severity.WARNING)]
    n = _int(act)
    name, suits = _PX4_OFFBOARD_LOSS_ACTIONS.get(n if n is not None else -1, ("unknown", False))
    if suits:
        return [Finding(
            Severity.INFO, "COM_OBL_RC_ACT", act, expected,
            f"on offboard loss (COM_OF_LOSS_T) PX4 switches to {name}",
        )]
    return [Finding(
        Severity.WARNING, "COM_OBL_RC_ACT", act, expected,
        f"COM_OBL_RC_ACT = {act:g}: on offboard loss PX4 switches to {name}. Set "
        "COM_OBL_RC_ACT to 5 (hold) or 4 (land) for a mocap flight",
    )]


def _px4_release(ctx: PreflightContext, p: Params) -> list[Finding]:
    if ctx.release_method == "servo":
        return [Finding(
            Severity.ERROR, "payload.release.method", None, "gripper or actuator",
            "PX4 does not act on MAV_CMD_DO_SET_SERVO: set payload.release.method to "
            '"gripper" (PD_GRIPPER_TYPE = 0) or "actuator" (an output function "Peripheral via '
            'Actuator Set n")',
        )]
    if ctx.release_method != "gripper":
        return []
    # PX4 v1.16's payload_deliverer has PD_GRIPPER_TYPE (-1 undefined, 0 servo) and
    # PD_GRIPPER_TO (src/modules/payload_deliverer/module.yaml); there is no PD_GRIPPER_EN.
    kind = p.get("PD_GRIPPER_TYPE")
    if kind is None:
        return [_missing("PD_GRIPPER_TYPE", "0", "payload.release.method is gripper")]
    if kind < 0:
        return [Finding(
            Severity.ERROR, "PD_GRIPPER_TYPE", kind, "0",
            f"PD_GRIPPER_TYPE = {kind:g} (undefined): PX4's payload deliverer has no gripper, so "
            "the payload cannot be released. Set PD_GRIPPER_TYPE to 0 (servo), give the "
            "gripper's output the function Gripper, and reboot",
        )]
    to = p.get("PD_GRIPPER_TO")
    if to is not None and to >= ctx.release_ack_timeout_s:
        return [Finding(
            Severity.WARNING, "PD_GRIPPER_TO", to, f"< {ctx.release_ack_timeout_s:g} s",
            f"PD_GRIPPER_TO = {to:g} s: PX4 acknowledges the release only after this; lower it "
            f"or raise payload.release.ack_timeout_s above {to:g} s",
        )]
    return []


# ---------------------------------------------------------------------------- ArduPilot
def _ap_guided(ctx: PreflightContext, p: Params) -> list[Finding]:
    out: list[Finding] = []
    if ctx.mode != "thrust":
        # Position targets are held without a timeout: GUID_TIMEOUT only governs velocity,
        # acceleration and attitude targets.
        return out
    opts = p.get("GUID_OPTIONS")
    if opts is None:
        out.append(_missing("GUID_OPTIONS", "bit 3 set (+8)", "thrust mode"))
    else:
        bits = _int(opts)
        if bits is None or not bits & GUID_OPTIONS_THRUST:
            fix = f" (GUID_OPTIONS = {bits | GUID_OPTIONS_THRUST})" if bits is not None else ""
            out.append(Finding(
                Severity.ERROR, "GUID_OPTIONS", opts, "bit 3 set (+8)",
                f"GUID_OPTIONS = {opts:g}: GUIDED reads the attitude target's thrust as a climb "
                f"rate. Set bit 3 (add 8){fix}",
            ))
    limit_s = ctx.max_offboard_loss_s
    t = p.get("GUID_TIMEOUT")
    if t is None:
        out.append(_missing("GUID_TIMEOUT", f"≤ {limit_s:g} s", "attitude-target timeout"))
    elif not math.isfinite(t) or t > limit_s:
        out.append(Finding(
            Severity.ERROR, "GUID_TIMEOUT", t, f"≤ {limit_s:g} s",
            f"GUID_TIMEOUT = {t:g} s: if the daemon stops, GUIDED holds its last attitude and "
            f"thrust that long. Set GUID_TIMEOUT to at most {limit_s:g} s",
        ))
    return out


def _ap_vision(ctx: PreflightContext, p: Params) -> list[Finding]:
    if not ctx.forward_vision:
        return []
    out: list[Finding] = []
    viso = p.get("VISO_TYPE")
    if viso is None:
        out.append(_missing("VISO_TYPE", "1 (MAVLink)", "the daemon forwards mocap as vision"))
    elif viso == VISO_TYPE_NONE:
        out.append(Finding(
            Severity.ERROR, "VISO_TYPE", viso, "1 (MAVLink)",
            "VISO_TYPE = 0: ArduPilot ignores the forwarded mocap poses. Set VISO_TYPE to 1 "
            "(MAVLink) and reboot",
        ))
    for name, what in (("EK3_SRC1_POSXY", "horizontal position"), ("EK3_SRC1_POSZ", "altitude")):
        v = p.get(name)
        if v is None:
            out.append(_missing(name, "6 (ExternalNav)", what, Severity.WARNING))
        elif v != EK3_SRC_EXTERNAL_NAV:
            out.append(Finding(
                Severity.WARNING, name, v, "6 (ExternalNav)",
                f"{name} = {v:g}: EKF3 takes its {what} from another source than the mocap. "
                f"Set {name} to 6 (ExternalNav)",
            ))
    return out


def _ap_release(ctx: PreflightContext, p: Params) -> list[Finding]:
    if ctx.release_method == "gripper":
        en = p.get("GRIP_ENABLE")
        if en is None:
            return [_missing("GRIP_ENABLE", "1", "payload.release.method is gripper")]
        if en != 1:
            return [Finding(
                Severity.ERROR, "GRIP_ENABLE", en, "1",
                f"GRIP_ENABLE = {en:g}: ArduPilot refuses MAV_CMD_DO_GRIPPER. Set GRIP_ENABLE "
                "to 1 (and GRIP_TYPE, GRIP_RELEASE) and reboot",
            )]
        return []
    if ctx.release_method != "servo":
        return []
    name = f"SERVO{ctx.servo_instance}_FUNCTION"
    fn = p.get(name)
    if fn is None:
        return [_missing(name, "0 (Disabled)", "payload.release.servo_instance")]
    n = _int(fn)
    if n is None or n not in _SERVO_SET_SERVO_OK:
        return [Finding(
            Severity.ERROR, name, fn, "0 (Disabled)",
            f"{name} = {fn:g}: the output is in use and ArduPilot refuses DO_SET_SERVO on it. "
            f"Set {name} to 0 (Disabled) or choose another payload.release.servo_instance",
        )]
    if n in _SERVO_RC_PASSTHRU:
        return [Finding(
            Severity.WARNING, name, fn, "0 (Disabled)",
            f"{name} = {fn:g} passes an RC channel through: a stick move overrides the "
            f"release PWM. Set {name} to 0 (Disabled)",
        )]
    return []


_RULES: dict[str, tuple[_Rule, ...]] = {
    "px4": (_px4_vision, _px4_offboard_loss, _px4_offboard_loss_action, _px4_release),
    "ardupilot": (_ap_guided, _ap_vision, _ap_release),
}


def required_params(autopilot: str, config: CompanionConfig) -> tuple[ParamSpec, ...]:
    """The parameters :func:`check_connect` reads for ``autopilot`` under ``config``."""
    ctx = PreflightContext.from_config(config)
    if autopilot == "px4":
        specs = [
            ParamSpec("EKF2_EV_CTRL", True),
            ParamSpec("EKF2_HGT_REF", True),
            ParamSpec("COM_OF_LOSS_T", False),
            ParamSpec("COM_OBL_RC_ACT", True),
        ]
        if ctx.release_method == "gripper":
            specs += [ParamSpec("PD_GRIPPER_TYPE", True), ParamSpec("PD_GRIPPER_TO", False)]
        return tuple(specs)
    if autopilot == "ardupilot":
        specs = []
        if ctx.mode == "thrust":
            specs += [ParamSpec("GUID_OPTIONS", True), ParamSpec("GUID_TIMEOUT", False)]
        if ctx.forward_vision:
            specs += [
                ParamSpec("VISO_TYPE", True),
                ParamSpec("EK3_SRC1_POSXY", True),
                ParamSpec("EK3_SRC1_POSZ", True),
            ]
        if ctx.release_method == "gripper":
            specs.append(ParamSpec("GRIP_ENABLE", True))
        elif ctx.release_method == "servo":
            specs.append(ParamSpec(f"SERVO{ctx.servo_instance}_FUNCTION", True))
        return tuple(specs)
    return ()


def check_connect(
    *, autopilot: str, params: Mapping[str, float], config: CompanionConfig
) -> list[Finding]:
    """All connect-time findings for ``autopilot`` (``px4`` / ``ardupilot``) with ``params``
    (name → value, unreadable names absent) under ``config``; errors first."""
    rules = _RULES.get(autopilot)
    if rules is None:
        return [Finding(
            Severity.ERROR, "autopilot", None, "px4 or ardupilot",
            f"autopilot {autopilot!r} is not PX4 or ArduPilot: set vehicle.autopilot",
        )]
    ctx = PreflightContext.from_config(config)
    found = [f for rule in rules for f in rule(ctx, params)]
    order = {Severity.ERROR: 0, Severity.WARNING: 1, Severity.INFO: 2}
    return sorted(found, key=lambda f: order[f.severity])


def check_offboard_entry(
    *, mocap_z_m: float, autopilot_z_ned_m: float, config: CompanionConfig
) -> list[Finding]:
    """Before offboard entry: the mocap altitude ``mocap_z_m`` (z up, metres) against the
    autopilot's local position ``autopilot_z_ned_m`` (NED, z down, metres).

    With vision as EKF2's height reference the two agree to the estimator's error; a
    difference above ``failsafe.max_mocap_autopilot_dz_m`` means the frames disagree (another
    height reference, a reset, stale vision) and the setpoints would jump at the switch.

    >>> from companion.config import CompanionConfig
    >>> [f.parameter for f in check_offboard_entry(
    ...     mocap_z_m=1.0, autopilot_z_ned_m=-0.7, config=CompanionConfig())]
    ['mocap_z_m']
    """
    limit_m = config.failsafe.max_mocap_autopilot_dz_m
    expected = f"|Δz| ≤ {limit_m:g} m"
    if not math.isfinite(mocap_z_m):
        return [Finding(Severity.ERROR, "mocap_z_m", mocap_z_m, expected,
                        "no mocap altitude: wait for poses before entering offboard")]
    if not math.isfinite(autopilot_z_ned_m):
        return [Finding(Severity.ERROR, "autopilot_z_ned_m", autopilot_z_ned_m, expected,
                        "the autopilot reports no local position: check that its estimator "
                        "fuses the forwarded vision (EKF2_EV_CTRL / VISO_TYPE)")]
    dz_m = mocap_z_m + autopilot_z_ned_m  # mocap up minus autopilot up
    if abs(dz_m) <= limit_m:
        return []
    return [Finding(
        Severity.ERROR, "mocap_z_m", mocap_z_m, expected,
        f"mocap altitude {mocap_z_m:.3f} m and autopilot altitude {-autopilot_z_ned_m:.3f} m "
        f"differ by {dz_m:+.3f} m (limit {limit_m:g} m, failsafe.max_mocap_autopilot_dz_m): "
        "offboard refused. Set the autopilot's height reference to vision (PX4 EKF2_HGT_REF = "
        "3, ArduPilot EK3_SRC1_POSZ = 6) and check that it fuses the forwarded poses",
    )]


def errors(findings: Iterable[Finding]) -> list[Finding]:
    """The findings of severity ``error``."""
    return [f for f in findings if f.severity is Severity.ERROR]


def has_errors(findings: Iterable[Finding]) -> bool:
    """True if any finding is an error (takeoff and offboard must be refused)."""
    return bool(errors(findings))


def format_findings(findings: Iterable[Finding]) -> str:
    """One line per finding, ``severity parameter=value: message`` (for logs and replies)."""
    lines = []
    for f in findings:
        value = "unread" if f.value is None else f"{f.value:g}"
        lines.append(f"{f.severity.value} {f.parameter}={value}: {f.message}")
    return "\n".join(lines)
