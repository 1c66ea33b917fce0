"""The daemon's configuration: pydantic models loaded from TOML.

Every field has a default, and the defaults fly the built-in SITL on loopback, so
``companion run`` with no file at all works against ``python -m sitl``. Unknown keys are
errors (``extra="forbid"``) so that a typo in a config file never silently falls back to a
default.

>>> cfg = load_config(None)
>>> cfg.vehicle.name, cfg.vehicle.mavlink_url, cfg.control.mode
('drone1', 'udpin://127.0.0.1:14540', <ActuationMode.THRUST: 'thrust'>)
>>> cfg.mocap_key
'vicon/drone1/pose'
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.errors import ConfigError
from companion.wire.mission import ActuationMode, DobSetting

if TYPE_CHECKING:
    from companion.control.law import LawConfig

__all__ = [
    "AuthConfig",
    "CompanionConfig",
    "ControlConfig",
    "DebugConfig",
    "FailsafeConfig",
    "HoverConfig",
    "LimitsConfig",
    "LogConfig",
    "MocapConfig",
    "PayloadConfig",
    "PredictorConfig",
    "ReleaseConfig",
    "StateConfig",
    "VehicleConfig",
    "ZenohConfig",
    "default_log_directory",
    "default_state_directory",
    "load_config",
]



class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleConfig(_Model):
    """Which vehicle, and the MAVLink link to its autopilot."""

    name: str = Field("drone1", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    mavlink_url: str = "udpin://127.0.0.1:14540"
    #: ``auto`` detects PX4 or ArduPilot from the autopilot type in the HEARTBEAT.
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    connect_timeout_s: float = Field(20.0, gt=0.0)
    #: Hover thrust if the autopilot parameter cannot be read (normalised 0..1).
    fallback_hover_thrust: float = Field(0.5, gt=0.0, lt=1.0)


class ZenohConfig(_Model):
    """zenoh endpoints: the session connects to the SITL / VICON bridge and listens for the
    mission client. Loopback only by default (see the README's security section)."""

    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7448"])
    #: Mocap key; ``None`` means ``vicon/<vehicle name>/pose``.
    mocap_key: str | None = None
    #: Extra zenoh config (path -> value), e.g. TLS and access control.
    extra: dict[str, Any] = Field(default_factory=dict)


class MocapConfig(_Model):
    """The mocap stream as the autopilot sees it: each newest pose is forwarded as a
    VISION_POSITION_ESTIMATE for the autopilot's estimator (PX4 EKF2, ArduPilot EKF3)."""

    #: Forward poses to the autopilot. Off only when the autopilot has another position
    #: source; the preflight check then warns if its estimator still waits for vision.
    forward_vision: bool = True
    #: 1-σ noise of the mocap position, metres (x, y, z variances of the forwarded covariance).
    #: PX4 uses max(this², EKF2_EVP_NOISE², (0.01 m)²) unless EKF2_EV_NOISE_MD = 1.
    position_noise_m: float = Field(0.001, gt=0.0, le=1.0)
    #: 1-σ noise of the mocap roll, pitch and yaw, radians (floored by EKF2_EVA_NOISE on PX4).
    attitude_noise_rad: float = Field(0.005, gt=0.0, le=1.0)
    #: A pose's capture time (``Pose.t_us``, Unix epoch on the mocap host) further than this
    #: from the companion's clock means the two clocks are not synchronised; such a pose is
    #: stamped with its forwarding time instead (no latency compensation), seconds.
    max_capture_skew_s: float = Field(0.5, gt=0.0, le=10.0)


class ControlConfig(_Model):
    """The control loop: actuation mode, DOB setting and its design."""

    mode: ActuationMode = ActuationMode.THRUST
    #: DOB setting used by a drop request that names none.
    dob: DobSetting = DobSetting.STANDARD
    #: Learning-filter method for the hybrid DOB's learning signal.
    #: ``lifted`` is the default: ``paper`` is problem (27) as printed, whose optimum is L = 0
    #: (the hybrid then equals the standard DOB; see ``companion design``).
    method: Literal["paper", "weighted", "lifted"] = "lifted"
    #: JSON design file (P̂, M, Q per mode) written by the experiment; ``None`` = built-in.
    design_file: Path | None = None
    sample_time_s: float = Field(0.01, gt=0.0, le=0.1)
    #: Motor/thrust lag of the built-in thrust-mode model, seconds.
    motor_lag_s: float = Field(0.03, gt=0.0, le=0.5)
    #: Q-filter cut-off of the built-in thrust-mode design, hertz.
    thrust_q_cutoff_hz: float = Field(2.0, gt=0.0, le=20.0)
    #: Q-filter cut-off for a position-mode P̂ identified by ``companion experiment``, hertz
    #: (the built-in position design keeps the paper's eq. (34) Q).
    position_q_cutoff_hz: float = Field(2.0, gt=0.0, le=20.0)
    #: Vehicle mass with payload used by the built-in thrust-mode model, kg.
    vehicle_mass_kg: float = Field(1.35, gt=0.0)
    #: xy position hold of the thrust mode (PX4 MPC_XY_* defaults).
    xy_p: float = Field(0.95, ge=0.0)
    xy_vel_p: float = Field(1.8, ge=0.0)
    xy_vel_i: float = Field(0.4, ge=0.0)
    xy_vel_d: float = Field(0.2, ge=0.0)
    xy_vel_max_m_s: float = Field(1.0, gt=0.0)


class LimitsConfig(_Model):
    """Limits of the DOB output and of the thrust command; any limit that fires is logged."""

    #: DOB output limits in thrust mode (normalised thrust, per second).
    thrust_dob_max_abs: float = Field(0.15, gt=0.0)
    thrust_dob_max_rate_per_s: float = Field(5.0, gt=0.0)
    #: DOB output limits in position mode (metres, metres per second).
    position_dob_max_abs_m: float = Field(0.4, gt=0.0)
    position_dob_max_rate_m_s: float = Field(4.0, gt=0.0)
    thrust_min: float = Field(0.12, ge=0.0, le=1.0)
    thrust_max: float = Field(0.9, ge=0.0, le=1.0)
    max_tilt_deg: float = Field(10.0, gt=0.0, le=45.0)

    @model_validator(mode="after")
    def _thrust_order(self) -> LimitsConfig:
        if self.thrust_min >= self.thrust_max:
            raise ValueError("limits.thrust_min must be below limits.thrust_max")
        return self


class HoverConfig(_Model):
    """What "hovering steadily" means before a drop is accepted."""

    default_alt_m: float = Field(1.0, gt=0.2, le=10.0)
    tolerance_m: float = Field(0.08, gt=0.0)
    max_speed_m_s: float = Field(0.15, gt=0.0)
    #: The altitude error must have stayed within tolerance for this long.
    steady_s: float = Field(1.0, ge=0.0)
    #: Minimum wait after offboard entry before takeoff reports ready; takeoff then waits
    #: until the vehicle hovers steadily (|z − z_ref| ≤ tolerance_m and |vz| ≤ max_speed_m_s
    #: for steady_s), so this is only a floor.
    settle_s: float = Field(0.0, ge=0.0)
    takeoff_timeout_s: float = Field(30.0, gt=0.0)
    #: Speed of the hold point along a ``goto`` leg, m/s.
    goto_speed_m_s: float = Field(0.5, gt=0.0, le=5.0)


class ReleaseConfig(_Model):
    """How the payload is released: DO_GRIPPER (default), DO_SET_ACTUATOR or DO_SET_SERVO."""

    method: Literal["gripper", "actuator", "servo"] = "gripper"
    gripper_instance: int = Field(1, ge=1)
    actuator_index: int = Field(1, ge=1, le=6)
    actuator_value: float = Field(1.0, ge=-1.0, le=1.0)
    servo_instance: int = Field(9, ge=1)
    servo_pwm: int = Field(1900, ge=800, le=2200)
    ack_timeout_s: float = Field(3.0, gt=0.0)


class PayloadConfig(_Model):
    capacity_kg: float = Field(0.19, gt=0.0)
    release: ReleaseConfig = ReleaseConfig()
    #: Drop window recorded from the release command (paper: 7.7 s).
    window_s: float = Field(7.7, gt=1.0)
    #: On start with no usable persisted payload state (fresh state directory, corrupt file),
    #: a vehicle that is disarmed on the ground counts as loaded: the operator put a payload
    #: on before starting the daemon. For the SITL and demos; off in production, where the
    #: operator confirms with ``python -m mission payload-attached``. Never overrides a
    #: persisted ``released`` / ``release_pending`` state, nor a vehicle in the air.
    assume_attached_on_start: bool = False


class FailsafeConfig(_Model):
    """Stale mocap and lost-link behaviour."""

    stale_mocap_timeout_s: float = Field(0.2, gt=0.0)
    stale_mocap_action: Literal["hold", "land"] = "hold"
    #: Without a HEARTBEAT for this long the link counts as lost (MAVSDK uses 3 s).
    link_lost_timeout_s: float = Field(3.0, gt=0.0)
    reconnect_initial_s: float = Field(0.5, gt=0.0)
    reconnect_max_s: float = Field(8.0, gt=0.0)
    reconnect_jitter: float = Field(0.25, ge=0.0, le=1.0)
    #: A control loop that did not iterate for this long (a hung event loop, a blocking
    #: call) does not resume commanding: ``loop_stalled``, nothing commanded. The autopilot's
    #: offboard-loss failsafe has taken over, or does so once the silence reaches
    #: COM_OF_LOSS_T; resuming the setpoints would put PX4 back into offboard on its own.
    #: Keep it below COM_OF_LOSS_T and above ``stale_mocap_timeout_s`` (the loop's idle wake).
    max_loop_gap_s: float = Field(0.5, gt=0.0)
    #: Offboard entry is refused when the mocap altitude and the autopilot's altitude differ
    #: by more than this, metres (the two frames disagree: a jump at the switch).
    max_mocap_autopilot_dz_m: float = Field(0.1, gt=0.0)
    #: The autopilot's offboard-loss timeout (PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT) may
    #: exceed ``stale_mocap_timeout_s`` by at most this, seconds: it is the backstop when the
    #: daemon itself stops sending.
    offboard_loss_margin_s: float = Field(1.0, ge=0.0)


class LogConfig(_Model):
    #: ``None``: ``$LOGS_DIRECTORY``, else ``$STATE_DIRECTORY/logs``, else
    #: ``$XDG_STATE_HOME/companion/logs`` (``~/.local/state/companion/logs``).
    directory: Path | None = None
    #: Rotate to a new file after this many megabytes.
    rotate_mb: float = Field(256.0, gt=0.0)


class StateConfig(_Model):
    #: Directory of the persisted payload state; ``None``: ``$STATE_DIRECTORY`` (systemd),
    #: else ``$XDG_STATE_HOME/companion`` (``~/.local/state/companion``).
    directory: Path | None = None


class DebugConfig(_Model):
    """Test hooks; all off by default and never needed in flight."""

    #: Serve ``companion/<vehicle>/debug_stall`` (``{"duration_s": S}``), which blocks the
    #: daemon's event loop for S seconds (a hung loop: the watchdog stall and the autopilot's
    #: offboard-loss failsafe can be tested).
    allow_stall: bool = False


class PredictorConfig(_Model):
    """The hybrid DOB's learning-signal predictor (``companion.predictor.provider``)."""

    #: Predictor weights (``.npz`` of ``companion train``); ``None``: the weights shipped in
    #: the package. A relative path is relative to the config file.
    weights: Path | None = None
    #: Learning-signal cache directory; ``None``: ``$STATE_DIRECTORY/learning_signals``, else
    #: ``$XDG_CACHE_HOME/companion/learning_signals`` (``~/.cache/companion/...``).
    cache_dir: Path | None = None


class AuthConfig(_Model):
    #: Per-vehicle token file (mode 0600, service user). ``None`` = no token check
    #: (loopback development only).
    token_file: Path | None = None


class CompanionConfig(_Model):
    """Root of the daemon's configuration (one TOML file, one table per section)."""

    vehicle: VehicleConfig = VehicleConfig()
    zenoh: ZenohConfig = ZenohConfig()
    mocap: MocapConfig = MocapConfig()
    control: ControlConfig = ControlConfig()
    limits: LimitsConfig = LimitsConfig()
    hover: HoverConfig = HoverConfig()
    payload: PayloadConfig = PayloadConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    log: LogConfig = LogConfig()
    auth: AuthConfig = AuthConfig()
    state: StateConfig = StateConfig()
    predictor: PredictorConfig = PredictorConfig()
    debug: DebugConfig = DebugConfig()

    @property
    def mocap_key(self) -> str:
        return self.zenoh.mocap_key or f"vicon/{self.vehicle.name}/pose"

    @property
    def log_directory(self) -> Path:
        return self.log.directory or default_log_directory()

    @property
    def state_directory(self) -> Path:
        return self.state.directory or default_state_directory()

    def law_config(self) -> LawConfig:
        """The control law's settings (:class:`companion.control.law.LawConfig`) from this
        config: the DOB limits of the configured mode, thrust and tilt limits, xy gains."""
        from companion.control.dob import DobLimits
        from companion.control.law import LawConfig, XyHoldGains

        c, lim = self.control, self.limits
        if c.mode == "thrust":
            dob_limits = DobLimits(
                max_abs=lim.thrust_dob_max_abs, max_rate_per_s=lim.thrust_dob_max_rate_per_s
            )
        else:
            dob_limits = DobLimits(
                max_abs=lim.position_dob_max_abs_m, max_rate_per_s=lim.position_dob_max_rate_m_s
            )
        return LawConfig(
            mode=c.mode,
            dob_limits=dob_limits,
            xy=XyHoldGains(
                p=c.xy_p,
                vel_p=c.xy_vel_p,
                vel_i=c.xy_vel_i,
                vel_d=c.xy_vel_d,
                vel_max_m_s=c.xy_vel_max_m_s,
            ),
            thrust_min=lim.thrust_min,
            thrust_max=lim.thrust_max,
            max_tilt_deg=lim.max_tilt_deg,
            default_alt_m=self.hover.default_alt_m,
            window_s=self.payload.window_s,
        )

    def snapshot(self) -> dict[str, Any]:
        """JSON-ready dict of the effective config (for the ``/config`` log channel)."""
        data: dict[str, Any] = self.model_dump(mode="json")
        data["effective"] = {
            "mocap_key": self.mocap_key,
            "log_directory": str(self.log_directory),
            "state_directory": str(self.state_directory),
        }
        return data


def default_state_directory(env: Mapping[str, str] | None = None) -> Path:
    """``$STATE_DIRECTORY`` (first entry) under systemd, else ``$XDG_STATE_HOME/companion``
    (``~/.local/state/companion``)."""
    env = os.environ if env is None else env
    if env.get("STATE_DIRECTORY"):
        return Path(env["STATE_DIRECTORY"].split(":")[0])
    base = env.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "companion"


def default_log_directory(env: dict[str, str] | None = None) -> Path:
    """Where flight logs go when the config does not say (systemd's directories first)."""
    env = dict(os.environ) if env is None else env
    if env.get("LOGS_DIRECTORY"):
        return Path(env["LOGS_DIRECTORY"].split(":")[0])
    if env.get("STATE_DIRECTORY"):
        return Path(env["STATE_DIRECTORY"].split(":")[0]) / "logs"
    base = env.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "companion" / "logs"


def load_config(path: str | Path | None) -> CompanionConfig:
    """Load and validate a TOML config; ``None`` gives the defaults (built-in SITL).

    Raises :class:`~companion.errors.ConfigError` naming the file and the offending field.
    """
    if path is None:
        return CompanionConfig()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {p} is not valid TOML: {exc}") from exc
    try:
        cfg = CompanionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"invalid config {p}: {exc}") from exc
    if cfg.control.design_file is not None and not cfg.control.design_file.is_absolute():
        design = (p.parent / cfg.control.design_file).resolve()
        cfg = cfg.model_copy(
            update={"control": cfg.control.model_copy(update={"design_file": design})}
        )
    rel = {
        k: (p.parent / v).resolve()
        for k, v in (("weights", cfg.predictor.weights), ("cache_dir", cfg.predictor.cache_dir))
        if v is not None and not v.is_absolute()
    }
    if rel:
        cfg = cfg.model_copy(update={"predictor": cfg.predictor.model_copy(update=rel)})
    if not math.isfinite(cfg.payload.capacity_kg):
        raise ConfigError(f"invalid config {p}: payload.capacity_kg must be finite")
    return cfg
