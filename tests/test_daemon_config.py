"""Daemon config: defaults fly the built-in SITL; TOML is validated strictly."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import default_log_directory, load_config
from companion.errors import ConfigError


def test_daemon_config_defaults_fly_the_sitl() -> None:
    """No file: loopback SITL endpoints, thrust mode, 0.19 kg, 0.2 s stale-mocap hold."""
    cfg = load_config(None)
    assert cfg.vehicle.name == "drone1"
    assert cfg.vehicle.mavlink_url == "udpin://127.0.0.1:14540"
    assert cfg.zenoh.connect == ["tcp/127.0.0.1:7447"]
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7448"]
    assert cfg.mocap_key == "vicon/drone1/pose"
    assert cfg.control.mode == "thrust"
    assert cfg.payload.capacity_kg == pytest.approx(0.19)
    assert cfg.payload.release.method == "gripper"
    assert cfg.failsafe.stale_mocap_timeout_s == pytest.approx(0.2)
    # a mocap lab: without mocap the autopilot has no position to hold (PX4 would descend)
    assert cfg.failsafe.stale_mocap_action == "land"


def test_daemon_config_has_no_resume_after_reconnect(tmp_path: Path) -> None:
    """Resuming offboard after a link restore would take control back without a request:
    the option is gone, and a config that still sets it is refused at start-up."""
    p = tmp_path / "c.toml"
    p.write_text("[failsafe]\nresume_offboard_after_reconnect = true\n")
    with pytest.raises(ConfigError, match="resume_offboard_after_reconnect"):
        load_config(p)


def test_daemon_config_toml_overrides(tmp_path: Path) -> None:
    """A TOML file overrides fields per section; a relative design file is resolved."""
    p = tmp_path / "c.toml"
    p.write_text(
        '[vehicle]\nname = "drone7"\n[control]\nmode = "position"\ndob = "hybrid"\n'
        'design_file = "design.json"\n[payload.release]\nmethod = "servo"\nservo_pwm = 1100\n'
        '[failsafe]\nstale_mocap_action = "hold"\n'
    )
    cfg = load_config(p)
    assert cfg.mocap_key == "vicon/drone7/pose"
    assert cfg.control.mode == "position"
    assert cfg.control.dob == "hybrid"
    assert cfg.control.design_file == tmp_path / "design.json"
    assert cfg.payload.release.servo_pwm == 1100
    assert cfg.failsafe.stale_mocap_action == "hold"
    assert cfg.snapshot()["vehicle"]["name"] == "drone7"


@pytest.mark.parametrize(
    "text",
    [
        "[vehicle]\nnmae = 'x'\n",  # unknown key
        "[control]\nmode = 'velocity'\n",  # bad literal
        "[limits]\nthrust_min = 0.9\nthrust_max = 0.5\n",  # inconsistent
        "[payload]\ncapacity_kg = -1\n",  # out of range
        "[failsafe]\nstale_mocap_timeout_s = 0\n",
        "[control\n",  # not TOML
    ],
)
def test_daemon_config_invalid_refused(tmp_path: Path, text: str) -> None:
    """Typos, bad values and broken TOML raise ConfigError naming the file."""
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"bad\.toml"):
        load_config(p)


def test_daemon_config_log_directory_from_systemd() -> None:
    """LOGS_DIRECTORY wins, then STATE_DIRECTORY/logs, then XDG_STATE_HOME."""
    assert default_log_directory({"LOGS_DIRECTORY": "/var/log/companion"}) == Path(
        "/var/log/companion"
    )
    assert default_log_directory({"STATE_DIRECTORY": "/var/lib/c"}) == Path("/var/lib/c/logs")
    assert default_log_directory({"XDG_STATE_HOME": "/x"}) == Path("/x/companion/logs")
