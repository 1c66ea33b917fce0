"""Parameter store with PX4 / ArduPilot names, MAVLink types and a stable index order.

Values are floats internally; INT32 parameters are rounded on ``set``. The index order is the
order of definition, which is what PARAM_REQUEST_LIST / PARAM_VALUE.param_index expose.

>>> p = ParamStore.px4()
>>> p.get("MPC_Z_VEL_P_ACC")
4.0
>>> p.set("MPC_THR_HOVER", float("nan"))   # NaN is ignored, the old value is kept
0.5
>>> p.index_of("MPC_XY_P") >= 0
True
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from sitl.mav import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

__all__ = ["ParamEntry", "ParamStore", "apply_assignments"]


@dataclass(slots=True)
class ParamEntry:
    """One parameter: ``name`` (≤ 16 chars), ``value`` and ``param_type`` (MAV_PARAM_TYPE)."""

    name: str
    value: float
    param_type: int
    min_value: float = -math.inf
    max_value: float = math.inf


_R = MAV_PARAM_TYPE_REAL32
_I = MAV_PARAM_TYPE_INT32

# name, default, type, min, max. Units in the comments (PX4 v1.16 defaults, mavlink-facts.md).
_PX4: tuple[tuple[str, float, int, float, float], ...] = (
    ("MPC_XY_P", 0.95, _R, 0.0, 2.0),  # 1/s
    ("MPC_Z_P", 1.0, _R, 0.0, 1.5),  # 1/s
    ("MPC_XY_VEL_P_ACC", 1.8, _R, 1.2, 5.0),  # (m/s²)/(m/s)
    ("MPC_XY_VEL_I_ACC", 0.4, _R, 0.0, 60.0),  # (m/s²)/m
    ("MPC_XY_VEL_D_ACC", 0.2, _R, 0.1, 2.0),  # (m/s²)/(m/s²)
    ("MPC_Z_VEL_P_ACC", 4.0, _R, 2.0, 15.0),
    ("MPC_Z_VEL_I_ACC", 2.0, _R, 0.2, 3.0),
    ("MPC_Z_VEL_D_ACC", 0.0, _R, 0.0, 2.0),
    ("MPC_THR_HOVER", 0.5, _R, 0.1, 0.8),  # normalised
    ("MPC_THR_MIN", 0.12, _R, 0.05, 1.0),
    ("MPC_THR_MAX", 1.0, _R, 0.0, 1.0),
    ("MPC_THR_XY_MARG", 0.3, _R, 0.0, 0.5),
    ("MPC_TILTMAX_AIR", 45.0, _R, 20.0, 89.0),  # deg
    ("MPC_XY_VEL_MAX", 12.0, _R, 0.0, 20.0),  # m/s
    ("MPC_Z_VEL_MAX_UP", 3.0, _R, 0.5, 8.0),  # m/s
    ("MPC_Z_VEL_MAX_DN", 1.5, _R, 0.5, 4.0),  # m/s
    ("MPC_TKO_SPEED", 1.5, _R, 1.0, 5.0),  # m/s
    ("MPC_TKO_RAMP_T", 3.0, _R, 0.0, 10.0),  # s
    ("MPC_LAND_SPEED", 0.7, _R, 0.6, 4.0),  # m/s
    ("MPC_USE_HTE", 0, _I, 0.0, 1.0),  # 1 = controller uses the hover-thrust estimate
    ("HTE_HT_NOISE", 0.0036, _R, 0.0001, 1.0),  # 1/s
    ("HTE_ACC_GATE", 3.0, _R, 1.0, 10.0),  # sigma
    ("HTE_HT_ERR_INIT", 0.1, _R, 0.0, 1.0),  # normalised
    ("HTE_THR_RANGE", 0.2, _R, 0.01, 0.4),  # normalised
    ("MIS_TAKEOFF_ALT", 2.5, _R, 0.0, 100.0),  # m
    ("COM_OF_LOSS_T", 1.0, _R, 0.0, 60.0),  # s
    ("COM_OBL_RC_ACT", 0, _I, 0.0, 7.0),  # 0 = position (hold without RC)
    ("COM_DISARM_LAND", 2.0, _R, -1.0, 20.0),  # s, < 0 disables
    ("COM_DISARM_PRFLT", 10.0, _R, -1.0, 20.0),  # s, < 0 disables
    ("COM_SPOOLUP_TIME", 1.0, _R, 0.0, 30.0),  # s
    ("LNDMC_TRIG_TIME", 1.0, _R, 0.1, 10.0),  # s
    ("PD_GRIPPER_TYPE", 0, _I, -1.0, 0.0),  # -1 undefined, 0 servo (PX4 v1.16 default 0)
    ("PD_GRIPPER_TYPE", 0, _I, -1.0, 0.0),  # 0 = servo
    ("PD_GRIPPER_TO", 1.0, _R, 0.0, 60.0),  # s
    # EKF2 set up for mocap as docs/deployment.md says (PX4 defaults in the comments). The
    # emulation's estimator does not read them; the daemon's preflight check does.
    ("EKF2_EV_CTRL", 11, _I, 0.0, 15.0),  # bits: 1 hpos, 2 vpos, 4 vel, 8 yaw (default 0)
    ("EKF2_HGT_REF", 3, _I, 0.0, 3.0),  # 0 baro, 1 GPS, 2 range, 3 vision (default 1)
    ("EKF2_GPS_CTRL", 0, _I, 0.0, 15.0),  # default 7
    ("EKF2_BARO_CTRL", 1, _I, 0.0, 1.0),  # default 1
    ("EKF2_MAG_TYPE", 5, _I, 0.0, 6.0),  # 5 = none: yaw from vision (default 0)
    ("EKF2_EV_DELAY", 0.0, _R, 0.0, 300.0),  # ms, on top of the vision timestamp (default 0)
    ("EKF2_EV_NOISE_MD", 0, _I, 0.0, 1.0),  # 0: message variance, params as floor
    ("EKF2_EVP_NOISE", 0.01, _R, 0.01, 1.0),  # m (default 0.1)
    ("EKF2_EVA_NOISE", 0.05, _R, 0.05, 1.0),  # rad (default 0.1)
    ("SYS_AUTOSTART", 4001, _I, 0.0, 9999999.0),
)

_ARDUPILOT: tuple[tuple[str, float, int, float, float], ...] = (
    ("PSC_POSXY_P", 1.0, _R, 0.0, 2.0),  # 1/s
    ("PSC_POSZ_P", 1.0, _R, 0.0, 3.0),  # 1/s
    ("PSC_VELXY_P", 2.0, _R, 0.1, 6.0),  # (m/s²)/(m/s)
    ("PSC_VELXY_I", 1.0, _R, 0.0, 10.0),
    ("PSC_VELXY_D", 0.5, _R, 0.0, 1.0),
    ("PSC_VELZ_P", 5.0, _R, 1.0, 8.0),
    ("PSC_VELZ_I", 1.0, _R, 0.0, 10.0),  # lumps PSC_ACCZ_I's integral action (documented)
    ("MOT_THST_HOVER", 0.5, _R, 0.125, 0.6875),  # normalised; as learned+saved (fw default 0.35)
    ("MOT_HOVER_LEARN", 2, _I, 0.0, 2.0),  # 0 off, 1 learn, 2 learn and save
    ("MOT_SPIN_MIN", 0.15, _R, 0.0, 0.3),  # normalised
    ("MOT_SPIN_MAX", 0.95, _R, 0.9, 1.0),
    ("ANGLE_MAX", 3000, _I, 1000.0, 8000.0),  # centi-degrees
    ("WPNAV_SPEED_UP", 250.0, _R, 10.0, 1000.0),  # cm/s
    ("WPNAV_SPEED_DN", 150.0, _R, 10.0, 500.0),  # cm/s
    ("LAND_SPEED", 50.0, _R, 30.0, 200.0),  # cm/s
    ("GUID_OPTIONS", 0, _I, 0.0, 65535.0),  # bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust
    ("GUID_TIMEOUT", 1.0, _R, 0.1, 5.0),  # s (ArduCopter default 3; docs/deployment.md: ≤ 1.2)
    ("DISARM_DELAY", 10, _I, 0.0, 127.0),  # s, auto-disarm on ground
    ("GRIP_ENABLE", 1, _I, 0.0, 1.0),
    ("GRIP_TYPE", 1, _I, 0.0, 3.0),  # 1 = servo
    # External navigation from the forwarded mocap, as docs/deployment.md says.
    ("VISO_TYPE", 1, _I, 0.0, 3.0),  # 0 none, 1 MAVLink
    ("EK3_SRC1_POSXY", 6, _I, 0.0, 6.0),  # 3 GPS, 6 ExternalNav
    ("EK3_SRC1_VELXY", 0, _I, 0.0, 6.0),  # 0 none (VISION_POSITION_ESTIMATE has no velocity)
    ("EK3_SRC1_POSZ", 6, _I, 0.0, 6.0),  # 1 baro, 3 GPS, 6 ExternalNav
    ("EK3_SRC1_VELZ", 0, _I, 0.0, 6.0),
    ("EK3_SRC1_YAW", 6, _I, 0.0, 8.0),  # 1 compass, 6 ExternalNav
    # Outputs: 33..36 motors 1..4; 0 disabled, i.e. free for DO_SET_SERVO (the hook on 9).
    ("SERVO1_FUNCTION", 33, _I, -1.0, 255.0),
    ("SERVO2_FUNCTION", 34, _I, -1.0, 255.0),
    ("SERVO3_FUNCTION", 35, _I, -1.0, 255.0),
    ("SERVO4_FUNCTION", 36, _I, -1.0, 255.0),
    ("SERVO5_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO6_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO7_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO8_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO9_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO10_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO11_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO12_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO13_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO14_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO15_FUNCTION", 0, _I, -1.0, 255.0),
    ("SERVO16_FUNCTION", 0, _I, -1.0, 255.0),
    ("SYSID_THISMAV", 1, _I, 1.0, 255.0),
)

# The attitude and rate controller of PX4 v1.16 (mc_att_control, mc_rate_control) and the thrust
# curve of its mixer; present only when the plant runs the rigid-body model.
_PX4_RATE_CONTROL: tuple[tuple[str, float, int, float, float], ...] = (
    ("MC_ROLL_P", 6.5, _R, 0.0, 12.0),  # 1/s
    ("MC_PITCH_P", 6.5, _R, 0.0, 12.0),  # 1/s
    ("MC_YAW_P", 2.8, _R, 0.0, 5.0),  # 1/s
    ("MC_YAW_WEIGHT", 0.4, _R, 0.0, 1.0),  # 1
    ("MC_ROLLRATE_MAX", 220.0, _R, 0.0, 1800.0),  # deg/s
    ("MC_PITCHRATE_MAX", 220.0, _R, 0.0, 1800.0),  # deg/s
    ("MC_YAWRATE_MAX", 200.0, _R, 0.0, 1800.0),  # deg/s
    ("MC_ROLLRATE_P", 0.15, _R, 0.01, 0.5),  # normalised torque per rad/s
    ("MC_ROLLRATE_I", 0.2, _R, 0.0, 10.0),
    ("MC_ROLLRATE_D", 0.003, _R, 0.0, 0.01),
    ("MC_ROLLRATE_K", 1.0, _R, 0.01, 5.0),
    ("MC_RR_INT_LIM", 0.3, _R, 0.0, 1.0),
    ("MC_PITCHRATE_P", 0.15, _R, 0.01, 0.6),
    ("MC_PITCHRATE_I", 0.2, _R, 0.0, 10.0),
    ("MC_PITCHRATE_D", 0.003, _R, 0.0, 0.01),
    ("MC_PITCHRATE_K", 1.0, _R, 0.01, 5.0),
    ("MC_PR_INT_LIM", 0.3, _R, 0.0, 1.0),
    ("MC_YAWRATE_P", 0.2, _R, 0.0, 0.6),
    ("MC_YAWRATE_I", 0.1, _R, 0.0, 10.0),
    ("MC_YAWRATE_D", 0.0, _R, 0.0, 0.01),
    ("MC_YAWRATE_K", 1.0, _R, 0.0, 5.0),
    ("MC_YR_INT_LIM", 0.3, _R, 0.0, 1.0),
    ("IMU_GYRO_CUTOFF", 40.0, _R, 0.0, 1000.0),  # Hz
    ("IMU_DGYRO_CUTOFF", 30.0, _R, 0.0, 1000.0),  # Hz
    ("THR_MDL_FAC", 0.0, _R, 0.0, 1.0),  # 1
    ("MPC_VELD_LP", 5.0, _R, 0.0, 10.0),  # Hz
)


class ParamStore:
    """Ordered parameters; ``version`` increments on every change (cheap cache invalidation)."""

    def __init__(self, entries: tuple[tuple[str, float, int, float, float], ...]) -> None:
        self._entries: list[ParamEntry] = [
            ParamEntry(name, float(value), ptype, lo, hi) for name, value, ptype, lo, hi in entries
        ]
        self._by_name: dict[str, ParamEntry] = {e.name: e for e in self._entries}
        self._index: dict[str, int] = {e.name: i for i, e in enumerate(self._entries)}
        self.version = 0

    @classmethod
    def px4(cls, *, rate_control: bool = False) -> ParamStore:
        """PX4 v1.16 multicopter defaults used by the emulation; ``rate_control`` adds the
        attitude/rate controller and mixer parameters (rigid-body plant)."""
        return cls(_PX4 + _PX4_RATE_CONTROL if rate_control else _PX4)

    @classmethod
    def ardupilot(cls) -> ParamStore:
        """ArduCopter defaults used by the emulation."""
        return cls(_ARDUPILOT)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[ParamEntry]:
        return iter(self._entries)

    def get(self, name: str) -> float:
        """Value of ``name``; ``KeyError`` if unknown."""
        return self._by_name[name].value

    def entry(self, name: str) -> ParamEntry:
        """The entry for ``name``; ``KeyError`` if unknown."""
        return self._by_name[name]

    def index_of(self, name: str) -> int:
        """0-based index in PARAM_REQUEST_LIST order; -1 if unknown."""
        return self._index.get(name, -1)

    def by_index(self, index: int) -> ParamEntry | None:
        """Entry at ``index`` or ``None`` when out of range."""
        if 0 <= index < len(self._entries):
            return self._entries[index]
        return None

    def list(self) -> list[tuple[str, float, int]]:
        """``(name, value, MAV_PARAM_TYPE)`` in index order."""
        return [(e.name, e.value, e.param_type) for e in self._entries]

    def set(self, name: str, value: float) -> float | None:
        """Set ``name`` and return the stored value; ``None`` if the name is unknown.

        NaN/inf are ignored (the current value is returned, as an autopilot answering a bad
        PARAM_SET with PARAM_VALUE would). Values are clamped to the parameter's range and
        INT32 parameters are rounded.
        """
        e = self._by_name.get(name)
        if e is None:
            return None
        try:
            v = float(value)
        except (TypeError, ValueError):
            return e.value
        if not math.isfinite(v):
            return e.value
        v = min(max(v, e.min_value), e.max_value)
        if e.param_type == MAV_PARAM_TYPE_INT32:
            v = float(round(v))
        if v != e.value:
            e.value = v
            self.version += 1
        return e.value


def apply_assignments(params: ParamStore, assignments: Sequence[str]) -> list[str]:
    """Apply ``NAME=VALUE`` assignments to ``params``; returns the errors (none: all set).

    A value outside the parameter's range is clamped, as PARAM_SET would store it.

    >>> p = ParamStore.px4()
    >>> apply_assignments(p, ["EKF2_EV_CTRL=0", "COM_OF_LOSS_T=10"]), p.get("COM_OF_LOSS_T")
    ([], 10.0)
    >>> apply_assignments(p, ["NOPE=1", "PD_GRIPPER_TYPE", "MPC_Z_P=x"])
    ['NOPE=1: unknown parameter', 'PD_GRIPPER_TYPE: expected NAME=VALUE',
     "MPC_Z_P=x: 'x' is not a number"]
    """
    errors = []
    for text in assignments:
        name, sep, raw = text.partition("=")
        name = name.strip()
        if not sep or not name:
            errors.append(f"{text}: expected NAME=VALUE")
            continue
        try:
            value = float(raw)
        except ValueError:
            errors.append(f"{text}: {raw.strip()!r} is not a number")
            continue
        if params.set(name, value) is None:
            errors.append(f"{text}: unknown parameter")
    return errors
