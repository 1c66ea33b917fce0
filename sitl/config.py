"""Plant configuration of the built-in SITL: a Tarot-650-class quadrotor with a hooked payload.

Every field carries its unit. The defaults model the paper's platform (section 4.1, Table 1):
Tarot 650 frame, 1.35 kg without payload, 15-inch props, payload capacity 0.19 kg rigidly hooked
under the drone, VICON at 100 Hz.

Thrust model (see :mod:`sitl.plant`): the maximum total thrust is

    T_max = thrust_to_weight · (drone_mass_kg + payload_capacity_kg) · g,

i.e. ``thrust_to_weight`` is relative to the maximum take-off mass. A normalised command
``u ∈ [0, 1]`` gives a steady-state thrust fraction ``f(u) = (1 − k)·u + k·u²`` with
``k = thrust_curve_quadratic``, the same linear/quadratic mix PX4's ``THR_MDL_FAC`` describes.

>>> cfg = PlantConfig()
>>> round(cfg.max_thrust_n, 2)
30.2
>>> load_plant_config(None) == cfg
True
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.errors import ConfigError

__all__ = [
    "DEFAULT_PLANT_TOML",
    "GRAVITY_M_S2",
    "PRESETS_DIR",
    "PlantConfig",
    "load_plant_config",
    "preset_names",
    "resolve_plant_path",
]

GRAVITY_M_S2 = 9.80665
DEFAULT_PLANT_TOML = Path(__file__).with_name("default_plant.toml")
PRESETS_DIR = Path(__file__).with_name("presets")


class PlantConfig(BaseModel):
    """Physical and sensor parameters of the simulated vehicle (SI units throughout)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    drone_mass_kg: float = Field(1.35, gt=0.0, description="mass without payload, kg")
    payload_mass_kg: float = Field(
        0.0, ge=0.0, description="payload hooked at start, kg (0 = none; ≤ payload_capacity_kg)"
    )
    payload_capacity_kg: float = Field(0.19, gt=0.0, description="maximum payload, kg")
    thrust_to_weight: float = Field(
        2.0, gt=1.0, le=6.0, description="max thrust / max take-off weight (drone + capacity), 1"
    )
    thrust_curve_quadratic: float = Field(
        0.3, ge=0.0, le=1.0, description="k in f(u) = (1-k)·u + k·u², 1 (THR_MDL_FAC-style)"
    )
    motor_time_constant_s: float = Field(0.05, gt=0.0, le=0.5, description="rotor lag, s")
    attitude_time_constant_s: float = Field(
        0.07, gt=0.0, le=0.5, description="closed-loop roll/pitch tracking time constant, s"
    )
    yaw_time_constant_s: float = Field(0.2, gt=0.0, le=2.0, description="yaw tracking, s")
    drag_coefficient: float = Field(
        0.25, ge=0.0, description="linear (rotor) drag, N per m/s, applied to each axis"
    )
    drag_quadratic_coefficient: float = Field(
        0.05, ge=0.0, description="quadratic (body) drag, N per (m/s)², along -v·|v|"
    )
    physics_rate_hz: float = Field(1000.0, ge=500.0, le=10000.0, description="integration, Hz")
    position_control_rate_hz: float = Field(
        100.0, ge=10.0, le=1000.0, description="autopilot position/attitude-setpoint loop, Hz"
    )
    release_delay_s: float = Field(0.05, ge=0.0, description="release command → payload free, s")
    release_jitter_s: float = Field(0.01, ge=0.0, description="uniform ± jitter on delay, s")
    release_actuator_index: int = Field(
        1, ge=1, le=6, description="DO_SET_ACTUATOR param index (1..6) wired to the hook"
    )
    release_actuator_threshold: float = Field(
        0.5, ge=-1.0, le=1.0, description="actuator value ≥ this releases, 1 (range −1..1)"
    )
    release_servo_instance: int = Field(
        9, ge=1, le=32, description="DO_SET_SERVO instance wired to the hook (ArduPilot)"
    )
    release_servo_pwm_us: float = Field(
        1700.0, ge=800.0, le=2200.0, description="DO_SET_SERVO PWM ≥ this releases, µs"
    )
    mocap_rate_hz: float = Field(100.0, gt=0.0, le=1000.0, description="VICON frame rate, Hz")
    mocap_noise_m: float = Field(0.0005, ge=0.0, description="position noise std-dev, m")
    mocap_latency_s: float = Field(0.005, ge=0.0, le=0.5, description="capture → available, s")
    battery_cells: int = Field(4, ge=1, le=12, description="LiPo cells in series, 1")
    battery_capacity_mah: float = Field(5000.0, gt=0.0, description="battery capacity, mAh")
    seed: int = Field(0, ge=0, description="RNG seed (noise, release jitter)")
    # --- opt-in models (the defaults keep the first-order plant and the truth-fed autopilot)
    rotor_thrust_max_n: float = Field(
        0.0, ge=0.0, description="thrust of one rotor at full command, N (SIH_T_MAX); "
        "0 = derive the total from thrust_to_weight"
    )
    attitude_model: Literal["first_order", "rigid_body"] = Field(
        "first_order", description="first_order: attitude follows its setpoint with a lag; "
        "rigid_body: 6-DOF body, four lagged rotors, PX4 attitude P + rate PID + mixer"
    )
    inertia_xx_kg_m2: float = Field(0.025, gt=0.0, description="roll inertia (SIH_IXX), kg·m²")
    inertia_yy_kg_m2: float = Field(0.025, gt=0.0, description="pitch inertia (SIH_IYY), kg·m²")
    inertia_zz_kg_m2: float = Field(0.030, gt=0.0, description="yaw inertia (SIH_IZZ), kg·m²")
    arm_length_m: float = Field(
        0.2, gt=0.0, description="rotor moment arm about roll and pitch (SIH_L_ROLL), m"
    )
    rotor_yaw_torque_max_n_m: float = Field(
        0.1, ge=0.0, description="reaction torque of one rotor at full command (SIH_Q_MAX), N·m"
    )
    angular_damping_n_m_s: float = Field(
        0.025, ge=0.0, description="angular damping (SIH_KDW), N·m per rad/s"
    )
    inner_loop_rate_hz: float = Field(
        400.0, ge=50.0, le=2000.0, description="attitude/rate controller rate (rigid_body), Hz"
    )
    gyro_noise_rad_s: float = Field(0.0, ge=0.0, description="gyro noise std-dev, rad/s")
    estimator: Literal["truth", "height_filter"] = Field(
        "truth", description="truth: the autopilot sees the plant state; height_filter: it "
        "sees a complementary filter of accel + noisy, delayed height with a wandering bias"
    )
    est_height_rate_hz: float = Field(8.0, gt=0.0, le=1000.0, description="height fixes, Hz")
    est_height_noise_m: float = Field(0.5, ge=0.0, description="height fix noise std-dev, m")
    est_height_delay_s: float = Field(0.0, ge=0.0, le=1.0, description="height fix delay, s")
    est_accel_noise_m_s2: float = Field(0.0, ge=0.0, description="accel noise std-dev, m/s²")
    est_accel_weight: float = Field(
        1.0, ge=0.0, le=1.0, description="share of the measured acceleration the prediction "
        "integrates, 1 (below 1 the estimate under-reports fast motion until the fixes catch up)"
    )
    est_bandwidth_rad_s: float = Field(
        1.0, gt=0.0, le=50.0, description="complementary filter crossover, rad/s"
    )
    est_damping: float = Field(
        1.0, gt=0.0, le=2.0, description="damping ratio of the height filter, 1 (critically "
        "damped; a Kalman filter of white acceleration and height noise has 0.707)"
    )
    est_output_tau_s: float = Field(
        0.25, ge=0.0, le=5.0, description="low-pass of the height innovation (EKF2_TAU_POS), s"
    )
    est_vel_noise_m_s: float = Field(
        0.0, ge=0.0, description="velocity fix noise std-dev (with the height fixes), m/s"
    )
    est_vel_bandwidth_rad_s: float = Field(
        0.0, ge=0.0, le=50.0, description="pull of the velocity fixes, rad/s (0 = not used)"
    )
    est_bias_std_m: float = Field(
        0.0, ge=0.0, description="stationary std-dev of the height-fix bias, m"
    )
    est_bias_time_s: float = Field(
        10.0, gt=0.0, description="correlation time of the height-fix bias (Gauss–Markov), s"
    )
    est_bias_mean_m: float = Field(
        0.0, description="mean height-fix bias (estimate − truth, up positive), m"
    )
    est_vel_lp_hz: float = Field(
        0.0, ge=0.0, description="low-pass of the velocity the controller sees, Hz (0 = off)"
    )
    autopilot_chain: Literal["simple", "px4"] = Field(
        "simple", description="px4: hover-thrust estimator on with PX4's integrator hand-over, "
        "velocity derivative from the estimate (MPC_VELD_LP), HTE fed by the estimate"
    )

    @model_validator(mode="after")
    def _check_consistency(self) -> PlantConfig:
        if self.payload_mass_kg > self.payload_capacity_kg + 1e-12:
            raise ValueError(
                f"payload_mass_kg {self.payload_mass_kg} exceeds payload_capacity_kg "
                f"{self.payload_capacity_kg}"
            )
        if self.release_jitter_s > self.release_delay_s:
            raise ValueError("release_jitter_s must not exceed release_delay_s")
        if self.position_control_rate_hz > self.physics_rate_hz:
            raise ValueError("position_control_rate_hz must not exceed physics_rate_hz")
        if self.est_output_tau_s * self.est_bandwidth_rad_s > 0.25:
            # the innovation low-pass sits inside the filter's loop: slower than ~1/(4ω) it
            # makes the estimator oscillate
            raise ValueError("est_output_tau_s · est_bandwidth_rad_s must not exceed 0.25")
        if self.max_thrust_n <= (self.drone_mass_kg + self.payload_mass_kg) * GRAVITY_M_S2:
            raise ValueError("max thrust cannot lift the drone with its payload")
        return self

    @property
    def max_thrust_n(self) -> float:
        """Total thrust of the four rotors at full command, N."""
        if self.rotor_thrust_max_n > 0.0:
            return 4.0 * self.rotor_thrust_max_n
        mtow_kg = self.drone_mass_kg + self.payload_capacity_kg
        return self.thrust_to_weight * mtow_kg * GRAVITY_M_S2


def _format_validation_error(exc: ValidationError, source: str) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown key {loc!r}")
        else:
            parts.append(f"{loc}: {err['msg']}")
    return f"{source}: " + "; ".join(parts)


def preset_names() -> list[str]:
    """Names of the plant presets shipped in ``sitl/presets`` (file stems)."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))


def resolve_plant_path(name_or_path: str | Path) -> Path:
    """A preset name (``px4-sih-quadx``) or a TOML path → the TOML path.

    An existing file wins over a preset of the same name; an unknown name raises
    :class:`companion.errors.ConfigError` listing the presets.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    preset = PRESETS_DIR / f"{name_or_path}.toml"
    if preset.is_file():
        return preset
    raise ConfigError(
        f"{name_or_path}: no such plant file or preset (presets: {', '.join(preset_names())})"
    )


def load_plant_config(path: Path | str | None = None) -> PlantConfig:
    """Load a :class:`PlantConfig` from TOML; ``None`` gives the defaults.

    ``path`` may also name a preset in ``sitl/presets`` (see :func:`resolve_plant_path`).

    The TOML may hold the keys at top level or under a ``[plant]`` table. Unknown keys and
    invalid values raise :class:`companion.errors.ConfigError` naming the key.
    """
    if path is None:
        return PlantConfig()
    path = Path(path)
    if not path.is_file() and (PRESETS_DIR / f"{path}.toml").is_file():
        path = PRESETS_DIR / f"{path}.toml"
    try:
        with path.open("rb") as fh:
            raw: dict[str, Any] = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read plant config: {exc}") from exc
    data = raw.get("plant", raw) if set(raw) <= {"plant"} else raw
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: [plant] must be a table")
    try:
        return PlantConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(exc, str(path))) from exc
