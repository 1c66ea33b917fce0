"""The daemon's configuration: pydantic models loaded from TOML.

Every field has a default, and the defaults fly the built-in SITL on loopback, except that the
mission API requires a token (``auth.required``): ``companion run`` needs ``auth.token_file``
or an explicit ``[auth] required = false`` to start. Unknown keys are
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
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.errors import ConfigError
from companion.wire.mission import ActuationMode, DobSetting

if TYPE_CHECKING:
    from companion.control.law import LawConfig

__all__ = [
    "ApiConfig",
    "AuthConfig",
    "CompanionConfig",
    "ControlConfig",
    "DebugConfig",
    "FailsafeConfig",
    "HoverConfig",
    "IdentifyConfig",
    "LimitsConfig",
    "LogConfig",
    "MocapConfig",
    "PayloadConfig",
    "PredictorConfig",
    "ReleaseCheckConfig",
    "ReleaseConfig",
    "StateConfig",
    "VehicleConfig",
    "ZenohConfig",
    "default_log_directory",
    "default_state_directory",
    "load_config",
    "merge_tables",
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

    # The receive gate (companion.daemon.mocap_gate): which well-formed poses the control loop
    # may use. Sender times are judged against the companion's monotonic receive clock, never
    # against each other alone, so no single frame can lock the stream out.
    #: A pose whose sender time is further than this from the receive-time estimate (the
    #: tracked sender-minus-receive clock offset) is refused ``future`` or ``late``, seconds.
    timestamp_window_s: float = Field(0.25, gt=0.0, le=10.0)
    #: Consecutive mutually consistent poses, with none accepted meanwhile, after which the
    #: gate re-anchors to them (a clock step on the mocap host, or a real position change
    #: beyond the jump gate); counted and alarmed. 10 frames = 0.1 s at 100 Hz, under the
    #: stale-mocap timeout.
    reanchor_frames: int = Field(10, ge=2, le=1000)
    #: Consistent poses needed before the first one is used (so one forged frame cannot be
    #: the anchor).
    acquire_frames: int = Field(3, ge=1, le=1000)
    #: Jump gate: a pose further than this from where the last accepted pose and velocity
    #: put it, plus half of ``max_accel_m_s2`` times the elapsed time squared, is refused
    #: ``jump``, metres (at 100 Hz and 2 g a real pose is within ~1 mm of the prediction).
    max_jump_m: float = Field(0.1, gt=0.0)
    #: Largest acceleration the jump gate allows for, m/s² (2 g); it widens the gate after a
    #: dropout, so a vehicle that moved while untracked is re-acquired.
    max_accel_m_s2: float = Field(20.0, gt=0.0)
    #: A pose implying a speed above this since the last accepted one is refused ``speed``,
    #: m/s.
    max_speed_m_s: float = Field(8.0, gt=0.0)
    #: The accepted-pose rate may differ from the design's 1/Ts (``control.sample_time_s``)
    #: by this fraction before ``status`` and the log warn.
    rate_tolerance: float = Field(0.05, gt=0.0, lt=1.0)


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
    #: A hybrid drop is refused (``rate_mismatch``) when the measured mocap rate is further
    #: than this fraction from the design's 1/Ts: the DOB and the learning signal are
    #: discrete-time filters of that sample time (0.05: 95–105 Hz for Ts = 0.01 s).
    sample_rate_tolerance: float = Field(0.05, gt=0.0, lt=1.0)
    #: Mass of the vehicle without its payload, kg (the built-in SITL's ``drone_mass_kg``).
    #: The release check (``payload.release_check``) adds the requested payload to it.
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
    #: A drop waits this long for a steady hover (then refuses ``not_hovering``), seconds.
    drop_wait_s: float = Field(10.0, ge=0.0, le=120.0)
    #: A drop whose DOB differs from the running one switches it in the hover first; the
    #: estimate the DOB held fades out over this time when it is switched off (bumpless),
    #: and the hover must then be steady again before the release, seconds.
    dob_switch_ramp_s: float = Field(1.0, ge=0.0, le=10.0)
    #: Speed of the hold point along a ``goto`` leg, m/s.
    goto_speed_m_s: float = Field(0.5, gt=0.0, le=5.0)


class IdentifyConfig(_Model):
    """The identification excitation of ``identify`` (mission API), flown from the hover on
    the DOB channel of ``control.mode``: collective thrust deviation (normalised) in thrust
    mode, the altitude setpoint (m) in position mode."""

    #: ``prbs`` (random ±amplitude levels) or ``multisine`` (0.05–8 Hz, Schroeder phases).
    signal: Literal["prbs", "multisine"] = "prbs"
    #: Excitation length when the request gives none, seconds.
    duration_s: float = Field(30.0, gt=0.0, le=600.0)
    #: Default ±amplitude, thrust mode (normalised thrust deviation).
    thrust_amplitude: float = Field(0.03, gt=0.0, le=0.2)
    #: Default ±amplitude, position mode (altitude setpoint, m).
    position_amplitude_m: float = Field(0.05, gt=0.0, le=0.5)
    #: Largest amplitude a request may ask for: thrust mode (normalised) ...
    max_thrust_amplitude: float = Field(0.08, gt=0.0, le=0.3)
    #: ... and position mode (m).
    max_position_amplitude_m: float = Field(0.2, gt=0.0, le=1.0)
    #: The excitation stops (reply ``aborted``) when the altitude leaves z_ref ± this, m.
    max_excursion_m: float = Field(0.3, gt=0.0, le=2.0)
    #: PRBS: each level is held for 1..this many samples.
    prbs_max_hold: int = Field(30, ge=1, le=1000)
    #: After the excitation the reply waits up to this long for the steady hover again (so
    #: the next command finds the vehicle settled; the reply's ``settled`` says whether), s.
    settle_timeout_s: float = Field(10.0, ge=0.0, le=120.0)


class ReleaseConfig(_Model):
    """How the payload is released: DO_GRIPPER (default), DO_SET_ACTUATOR or DO_SET_SERVO."""

    method: Literal["gripper", "actuator", "servo"] = "gripper"
    gripper_instance: int = Field(1, ge=1)
    actuator_index: int = Field(1, ge=1, le=6)
    actuator_value: float = Field(1.0, ge=-1.0, le=1.0)
    servo_instance: int = Field(9, ge=1)
    servo_pwm: int = Field(1900, ge=800, le=2200)
    ack_timeout_s: float = Field(3.0, gt=0.0)


class ReleaseCheckConfig(_Model):
    """The physics check after a release (:mod:`companion.flight.release_check`): the DOB's
    disturbance estimate d̂_o must step by the payload's weight, in the DOB's units.

    ``delay_s`` after the release command the estimate is judged on its mean over the last
    ``average_s``; ``ratio`` = that mean over the expected one for the requested mass.
    ``ratio < min_ratio`` → ``release_unconfirmed`` (nothing fell); ``|ratio − 1| >
    mass_tolerance`` → ``mass_mismatch``; else ``release_confirmed``. Measured on the
    in-process built-in SITL (``fly_drop``, thrust mode, 0.095 kg requested): ratio 0.84–1.00
    over seeds 0, 3, 7 with the standard DOB, 1.03 with the DOB off; 0.145 kg on the plant:
    1.35 and 1.50; nothing on the plant: −0.04. Position mode: 0.98 (standard DOB) and
    0.94 (DOB off), 0.145 kg on the plant 1.50 and 1.43, nothing on the plant 0.01. The
    daemon against the real-time SITL (``tests/test_daemon_sitl.py``): PX4 thrust hybrid 1.09,
    ArduPilot thrust standard 0.99, PX4 position standard 1.03, position DOB off 1.11–1.18.
    """

    delay_s: float = Field(1.0, gt=0.0, le=5.0)
    average_s: float = Field(0.4, gt=0.0, le=5.0)
    min_ratio: float = Field(0.4, gt=0.0, lt=1.0)
    mass_tolerance: float = Field(0.25, gt=0.0, le=1.0)
    #: Thrust mode: the thrust curve the daemon's command sees, ``f(u) = (1 − k)·u + k·u²``
    #: (PX4's THR_MDL_FAC form). 0.3: the built-in SITL's plant (its PX4 keeps THR_MDL_FAC
    #: = 0, as PX4's default does, so the motors' curve reaches the command); set 0 when
    #: THR_MDL_FAC linearises the motors.
    thrust_curve_k: float = Field(0.3, ge=0.0, le=1.0)
    #: Position mode: the autopilot's altitude loop (PX4 MPC_Z_P 1/s, MPC_Z_VEL_P_ACC 1/s,
    #: MPC_Z_VEL_I_ACC 1/s²; PX4 defaults), the model through which the expected estimate
    #: of the weight step is simulated.
    z_p: float = Field(1.0, gt=0.0)
    z_vel_p: float = Field(4.0, gt=0.0)
    z_vel_i: float = Field(2.0, ge=0.0)
    #: Position mode: whether the verdict acts (stops d̂_l when nothing fell, sets the
    #: payload state and the reply code) or is only reported. Off by default: through PX4's
    #: EKF2 on vision the estimate's first second is not a reliable weight — three releases
    #: of the same 0.145 kg on PX4 v1.16 SIH gave ratios 0.23, 0.69 and 1.01 — so the ack
    #: alone decides there. Thrust mode always acts (ratios 0.84–1.09 on every vehicle).
    position_mode_acts: bool = False

    @model_validator(mode="after")
    def _window(self) -> ReleaseCheckConfig:
        if self.average_s > self.delay_s:
            raise ValueError("release_check.average_s must not exceed delay_s")
        return self


class PayloadConfig(_Model):
    capacity_kg: float = Field(0.19, gt=0.0)
    release: ReleaseConfig = ReleaseConfig()
    release_check: ReleaseCheckConfig = ReleaseCheckConfig()
    #: Drop window recorded from the release command (paper: 7.7 s).
    window_s: float = Field(7.7, gt=1.0)
    #: On the first start on a fresh state directory (no state file ever written), a
    #: vehicle that is disarmed on the ground counts as loaded: the operator put a payload on
    #: before starting the daemon. For the SITL and demos; off in production, where the
    #: operator confirms with ``companion payload attached`` (daemon stopped). Never applies
    #: to a corrupt, unreadable or foreign state file (it may hide a release), nor overrides a
    #: persisted ``released`` / ``release_pending`` state, nor a vehicle in the air.
    assume_attached_on_start: bool = False


class FailsafeConfig(_Model):
    """Stale mocap and lost-link behaviour."""

    stale_mocap_timeout_s: float = Field(0.2, gt=0.0)
    #: What the autopilot is told when mocap goes stale. ``land`` (default): in a mocap lab
    #: the mocap *is* the position source, so once it is stale PX4 without GPS and without
    #: vision has no position estimate and cannot hold a position — it would fall back to a
    #: descent (land) itself. ``land`` descends where the vehicle is (attitude and the
    #: barometer/range sensor suffice). ``hold`` only where the autopilot has another
    #: position source (GPS outdoors, optical flow), or in the SITL.
    stale_mocap_action: Literal["hold", "land"] = "land"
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
    #: Retention, applied when the daemon opens its log (:mod:`companion.flightlog.files`):
    #: logs older than ``max_age_days`` are deleted, then the oldest until all take at most
    #: ``max_total_mb``; the current log is never deleted. A daemon log grows by about
    #: 1.3 MB per minute of flight (21 kB/s measured on an in-process drop flight), so the
    #: default 4000 MB keeps some 50 hours of flight on a 16–32 GB SD card.
    max_total_mb: float = Field(4000.0, gt=0.0)
    max_age_days: float = Field(90.0, gt=0.0)
    #: ``takeoff`` and ``drop`` are refused ``disk_full`` when the log or the state
    #: directory has less than this free (megabytes; ~4 h of logging at the rate above).
    min_free_mb: float = Field(300.0, ge=0.0)


class StateConfig(_Model):
    #: Directory of the persisted payload state; ``None``: ``$STATE_DIRECTORY`` (systemd),
    #: else ``$XDG_STATE_HOME/companion`` (``~/.local/state/companion``).
    directory: Path | None = None


class DebugConfig(_Model):
    """Test hooks; all off by default and never needed in flight."""

    #: Serve ``companion/<vehicle>/debug_stall`` (``{"v": 1, "cmd": "debug_stall",
    #: "duration_s": S}``), which blocks the daemon's event loop for S seconds (a hung loop:
    #: the watchdog stall and the autopilot's offboard-loss failsafe can be tested). Served
    #: only with a token (``auth.token_file``), to signed requests.
    allow_stall: bool = False


class PredictorConfig(_Model):
    """The hybrid DOB's learning-signal predictor (``companion.predictor.provider``)."""

    #: Predictor weights (``.npz`` of ``companion train``); ``None``: the weights shipped in
    #: the package. A relative path is relative to the config file.
    weights: Path | None = None
    #: Learning-signal cache directory; ``None``: ``$STATE_DIRECTORY/learning_signals``, else
    #: ``$XDG_CACHE_HOME/companion/learning_signals`` (``~/.cache/companion/...``).
    cache_dir: Path | None = None
    #: ``manifest.json`` of ``companion learn`` (``DIR/companion.toml`` names it): weights,
    #: cached signals and design are checked against it at start, and a hybrid drop is
    #: refused ``unsupported`` naming any mismatch. ``None``: no binding check beyond the
    #: weights' own mode.
    manifest: Path | None = None
    #: After each completed hybrid drop, refine that mass's cached learning signal from the
    #: logged tracking error (iterative learning, ``companion.predictor.refine``).
    refine_after_drop: bool = False
    #: Learning gain γ of the refinement step ``d_l ← d_l + γ·L{e}`` (0 < γ ≤ 1).
    refine_gain: float = Field(0.5, gt=0.0, le=1.0)
    #: Largest change of any d_l sample in one refinement, as a fraction of the DOB output's
    #: magnitude limit (``limits.*dob_max_abs*``).
    refine_max_step: float = Field(0.25, gt=0.0, le=1.0)
    #: A refinement is reverted when the next drop at that mass has an l2 above
    #: ``refine_revert_ratio`` × the previous drop's plus ``refine_noise_m`` (metres).
    refine_revert_ratio: float = Field(1.1, ge=1.0)
    refine_noise_m: float = Field(0.003, ge=0.0)
    #: A mass with no refinement of its own takes the corrections of refined masses within
    #: this distance (scaled by the mass ratio, weighted by closeness), kg.
    refine_neighbour_kg: float = Field(0.02, ge=0.0)
    #: Zero-phase low-pass of each refinement step (the ILC's Q filter), hertz; 0: none.
    refine_lowpass_hz: float = Field(5.0, ge=0.0)


class AuthConfig(_Model):
    """Request signing of the mission API (``companion.daemon.auth``)."""

    #: Refuse to start without a token. ``false`` runs the mission API unauthenticated
    #: (loopback development, the SITL) and logs a warning every
    #: ``unauthenticated_warning_period_s``.
    required: bool = True
    #: Per-vehicle token file (mode 0600, owned by the service user). ``None``:
    #: ``$CONFIGURATION_DIRECTORY/mission.token`` under systemd (``/etc/companion``), else
    #: none. With a token every command is signed, ``status`` and ``debug_stall`` included.
    token_file: Path | None = None
    #: Largest accepted difference between a request's ``auth.ts`` and the daemon's reference
    #: clock (monotonic-anchored, never going back; ``companion.daemon.replay``), seconds.
    max_skew_s: float = Field(5.0, gt=0.0, le=300.0)
    #: Cap on remembered nonces (persisted in the state directory); beyond it new signed
    #: requests are refused ``replayed`` until old ones expire.
    max_nonces: int = Field(4096, ge=16, le=1_000_000)
    #: Period of the "mission API unauthenticated" warning when ``required = false``, s.
    unauthenticated_warning_period_s: float = Field(60.0, gt=0.0)


class ApiConfig(_Model):
    """Admission limits of the mission API (``companion.daemon.mission_api``)."""

    #: Requests admitted and not yet answered (parsing, running commands); beyond it a new
    #: request is answered ``busy`` at once.
    max_in_flight: int = Field(16, ge=1, le=1024)
    #: Token-bucket rate limit per command key (``companion/<vehicle>/<cmd>``): sustained
    #: requests per second and burst size; beyond it ``rate_limited`` is answered at once.
    rate_per_key_hz: float = Field(20.0, gt=0.0)
    burst_per_key: int = Field(20, ge=1)


class CompanionConfig(_Model):
    """Root of the daemon's configuration (one TOML file, one table per section)."""

    vehicle: VehicleConfig = VehicleConfig()
    zenoh: ZenohConfig = ZenohConfig()
    mocap: MocapConfig = MocapConfig()
    control: ControlConfig = ControlConfig()
    limits: LimitsConfig = LimitsConfig()
    hover: HoverConfig = HoverConfig()
    identify: IdentifyConfig = IdentifyConfig()
    payload: PayloadConfig = PayloadConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    log: LogConfig = LogConfig()
    auth: AuthConfig = AuthConfig()
    api: ApiConfig = ApiConfig()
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
            dob_off_ramp_s=self.hover.dob_switch_ramp_s,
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


#: Path-valued keys resolved relative to the file that sets them.
_RELATIVE_PATH_KEYS = (
    ("control", "design_file"),
    ("predictor", "weights"),
    ("predictor", "cache_dir"),
    ("predictor", "manifest"),
)


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {p} is not valid TOML: {exc}") from exc
    for section, key in _RELATIVE_PATH_KEYS:
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get(key), str):
            value = Path(table[key]).expanduser()
            if not value.is_absolute():
                table[key] = str((p.parent / value).resolve())
    return data


def merge_tables(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` key by key (tables recursively, other values replaced).

    >>> merge_tables({"a": {"x": 1, "y": 2}, "b": 1}, {"a": {"y": 3}})
    {'a': {'x': 1, 'y': 3}, 'b': 1}
    """
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def load_config(path: str | Path | Sequence[str | Path] | None) -> CompanionConfig:
    """Load and validate a TOML config; ``None`` (or an empty list) gives the defaults.

    Several files are merged key by key in order (later files win; tables merge, other values
    are replaced), e.g. a base config and the ``companion.toml`` fragment of ``companion
    learn``. Relative paths (design file, predictor weights, cache, manifest) are relative to
    the file that sets them. Raises :class:`~companion.errors.ConfigError` naming the files
    and the offending field.
    """
    if path is None:
        return CompanionConfig()
    paths = [Path(path)] if isinstance(path, str | Path) else [Path(p) for p in path]
    if not paths:
        return CompanionConfig()
    data: dict[str, Any] = {}
    for p in paths:
        data = merge_tables(data, _read_toml(p))
    names = ", ".join(str(p) for p in paths)
    try:
        cfg = CompanionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"invalid config {names}: {exc}") from exc
    if not math.isfinite(cfg.payload.capacity_kg):
        raise ConfigError(f"invalid config {names}: payload.capacity_kg must be finite")
    return cfg
