"""Plant and configuration of the built-in SITL (sitl/config.py, sitl/plant.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.errors import ConfigError
from sitl import (
    DEFAULT_PLANT_TOML,
    GRAVITY_M_S2,
    PlantConfig,
    QuadPlant,
    load_plant_config,
    thrust_fraction,
    thrust_norm_for_fraction,
)


def test_config_default_toml_matches_model_defaults() -> None:
    """The shipped default_plant.toml documents exactly the model defaults."""
    assert load_plant_config(DEFAULT_PLANT_TOML) == PlantConfig()
    assert load_plant_config(None) == PlantConfig()


def test_config_default_toml_lists_every_key() -> None:
    """Every PlantConfig field appears in default_plant.toml."""
    text = DEFAULT_PLANT_TOML.read_text()
    for name in PlantConfig.model_fields:
        assert f"\n{name} = " in text, name


def test_config_unknown_key_names_the_key(tmp_path: Path) -> None:
    """An unknown TOML key is a ConfigError that names the key."""
    path = tmp_path / "plant.toml"
    path.write_text("drone_mass_kg = 1.4\nmotor_tau = 0.1\n")
    with pytest.raises(ConfigError, match="motor_tau"):
        load_plant_config(path)


def test_config_plant_table_is_accepted(tmp_path: Path) -> None:
    """Keys may sit under a [plant] table."""
    path = tmp_path / "plant.toml"
    path.write_text("[plant]\npayload_mass_kg = 0.145\nseed = 3\n")
    cfg = load_plant_config(path)
    assert cfg.payload_mass_kg == 0.145
    assert cfg.seed == 3


def test_config_payload_over_capacity_rejected(tmp_path: Path) -> None:
    """A payload above the 0.19 kg capacity and a non-positive mass are rejected."""
    path = tmp_path / "plant.toml"
    path.write_text("payload_mass_kg = 0.25\n")
    with pytest.raises(ConfigError, match="payload"):
        load_plant_config(path)
    with pytest.raises(ValueError):
        PlantConfig(drone_mass_kg=0.0)


def test_plant_thrust_curve_inverse_roundtrip() -> None:
    """thrust_norm_for_fraction inverts thrust_fraction over 0..1 (tolerance 1e-12)."""
    for k in (0.0, 0.3, 1.0):
        for i in range(11):
            u = i / 10
            assert thrust_norm_for_fraction(thrust_fraction(u, k), k) == pytest.approx(u, abs=1e-12)


def test_plant_true_hover_thrust_near_but_not_param() -> None:
    """Default empty drone hovers at ≈0.513, close to but not MPC_THR_HOVER 0.5."""
    p = QuadPlant(PlantConfig())
    h = p.hover_thrust_true()
    assert 0.505 < h < 0.53
    f = thrust_fraction(h, 0.3)
    assert f * PlantConfig().max_thrust_n == pytest.approx(1.35 * GRAVITY_M_S2, rel=1e-9)


def test_plant_ground_contact_unpowered_stays_at_zero() -> None:
    """With zero or sub-hover thrust the plant sits on the ground and never falls through."""
    p = QuadPlant(PlantConfig())
    p.advance(2000)
    assert (p.z_m, p.vz_m_s, p.in_contact) == (0.0, 0.0, True)
    p.set_command(thrust_norm=0.4, roll_rad=0.2, pitch_rad=0.0, yaw_rad=0.0)
    p.advance(2000)
    assert (p.z_m, p.x_m, p.roll_rad, p.in_contact) == (0.0, 0.0, 0.0, True)


def test_plant_lifts_off_above_hover_and_lands_without_penetration() -> None:
    """Above-hover thrust lifts off; cutting thrust falls back to z = 0 exactly."""
    p = QuadPlant(PlantConfig())
    p.set_command(thrust_norm=0.6, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    p.advance(1000)
    assert p.z_m < -0.05
    assert not p.in_contact
    p.set_command(thrust_norm=0.0, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    p.advance(3000)
    assert (p.z_m, p.in_contact) == (0.0, True)


def test_plant_motor_lag_first_order() -> None:
    """Rotor speed reaches 1 − e⁻¹ of a step after motor_time_constant_s (tolerance 1 %)."""
    cfg = PlantConfig()
    p = QuadPlant(cfg)
    p.set_command(thrust_norm=1.0, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    p.advance(round(cfg.motor_time_constant_s * cfg.physics_rate_hz))
    assert p.rotor_speed_norm == pytest.approx(1.0 - math.exp(-1.0), rel=0.01)


def test_plant_release_after_delay_within_jitter() -> None:
    """The payload is freed release_delay_s ± release_jitter_s after the command; mass steps."""
    for seed in range(8):
        cfg = PlantConfig(payload_mass_kg=0.145, seed=seed)
        p = QuadPlant(cfg)
        p.advance(100)
        t_cmd = p.time_s
        p.schedule_release()
        p.advance(200)
        assert p.released_at_s is not None
        delay = p.released_at_s - t_cmd
        assert cfg.release_delay_s - cfg.release_jitter_s - 1e-3 <= delay
        assert delay <= cfg.release_delay_s + cfg.release_jitter_s + 1e-3
        assert p.mass_kg == pytest.approx(1.35)
        assert not p.payload_attached
