"""ControlLaw in-process, faster than real time: hover, drops, bumpless DOB enable."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import CompanionConfig, ControlConfig, load_config
from companion.control.design import (
    builtin_position_design,
    builtin_thrust_design,
    design_for_mode,
    load_design_file,
)
from companion.control.law import ControlLaw
from companion.metrics import compute_drop_metrics
from companion.wire.mission import ActuationMode, DobSetting

G = 9.80665
DT = 0.01


class _ThrustPlant:
    """Reference plant for unit tests: point mass, thrust ∝ command with first-order lag τ;
    hover thrust exactly ``hover`` with the payload attached. 1 ms Euler sub-steps."""

    def __init__(self, *, hover: float = 0.5, m0_kg: float = 1.35, payload_kg: float = 0.095):
        self.m0, self.m = m0_kg, m0_kg + payload_kg
        self.k_n = self.m * G / hover
        self.z, self.v, self.thrust = 1.0, 0.0, hover

    def step(self, cmd: float, dt_s: float = DT) -> None:
        for _ in range(10):
            h = dt_s / 10
            self.thrust += (cmd - self.thrust) * h / 0.03
            a = self.thrust * self.k_n / self.m - G
            self.v += a * h
            self.z += self.v * h


def _fly(dob: str, *, drop_at_s: float = 3.0, noise_m: float = 0.0005, seed: int = 1):
    cfg = load_config(None)
    law = ControlLaw(
        cfg.law_config(), design_for_mode("thrust", hover_thrust=0.5), hover_thrust=0.5
    )
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    plant = _ThrustPlant()
    law.engage(z_m=plant.z, xy_m=(0.0, 0.0))
    rng = np.random.default_rng(seed)
    outs = []
    for k in range(2000):
        t = k * DT
        out = law.step(plant.z + rng.normal(0.0, noise_m), (0.0, 0.0), t)
        outs.append(out)
        if k == int(drop_at_s / DT):
            law.begin_drop(None, DobSetting(dob), t)
            plant.m = plant.m0
        if law.drop_window_done:
            break
        plant.step(out.setpoint.thrust_norm)
    w = law.drop_window()
    assert law.drop_t0_s is not None
    m = compute_drop_metrics(w.t_s, w.z_m, w.z_ref_m, law.drop_t0_s)
    return law, outs, m.l2_m, m.max_dev_m


def test_control_law_hover_holds() -> None:
    """Before the drop the hover stays within 5 mm with 0.5 mm mocap noise."""
    _, outs, _, _ = _fly("none")
    z = np.array([o.dob.z_m for o in outs[50:300]])
    assert np.max(np.abs(z - 1.0)) < 0.005
    thrust = np.array([o.setpoint.thrust_norm for o in outs[50:300]])
    assert np.all(np.abs(thrust - 0.5) < 0.05)


def test_control_law_standard_beats_none() -> None:
    """A 0.095 kg drop: the standard DOB's L2 and max deviation are well below no-DOB."""
    law_n, _, l2_none, max_none = _fly("none")
    _, _, l2_std, max_std = _fly("standard")
    w = law_n.drop_window()  # the sample at or before the release, then 7.7 s at 100 Hz
    assert w.z_m.size == 770  # release right after the sample at t0
    assert w.t_s[0] <= law_n.drop_t0_s < w.t_s[1]
    assert l2_std < 0.5 * l2_none
    assert max_std < max_none


def test_control_law_bumpless_dob_enable() -> None:
    """Enabling the DOB in a steady hover leaves the thrust command continuous."""
    cfg = load_config(None)
    law = ControlLaw(cfg.law_config(), builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    plant = _ThrustPlant(hover=0.5)
    law.engage(z_m=1.0, xy_m=(0.0, 0.0), thrust_norm=0.52)  # trim differs from hover param
    prev = None
    jumps = []
    for k in range(600):
        out = law.step(plant.z, (0.0, 0.0), k * DT)
        if prev is not None:
            jumps.append(abs(out.setpoint.thrust_norm - prev))
        if k == 400:
            law.set_dob("standard")
        prev = out.setpoint.thrust_norm
        plant.step(out.setpoint.thrust_norm)
    assert law.dob_mode == "standard"
    assert max(jumps[395:]) < 1e-3


def test_control_law_hybrid_learning_signal_starts_at_release() -> None:
    """Hybrid: d̂_l is 0 before begin_drop and plays sample 0 on the next step."""
    cfg = load_config(None)
    law = ControlLaw(cfg.law_config(), builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    assert law.step(1.0, (0.0, 0.0), 0.0).dob.d_hat_l == 0.0
    law.begin_drop([0.01, 0.02, 0.03], "hybrid", 0.0)
    got = [law.step(1.0, (0.0, 0.0), (k + 1) * DT).dob.d_hat_l for k in range(5)]
    assert got == pytest.approx([0.01, 0.02, 0.03, 0.0, 0.0])
    with pytest.raises(ValueError):
        law.begin_drop(None, "hybrid", 1.0)


def test_control_law_lost_frames_keep_learning_signal_on_time() -> None:
    """A gap in the mocap seq skips the d̂_l samples that were due meanwhile (and counts them)."""
    cfg = load_config(None)
    law = ControlLaw(cfg.law_config(), builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    law.step(1.0, (0.0, 0.0), 0.0, seq=100)
    law.begin_drop([0.01 * (i + 1) for i in range(10)], "hybrid", 0.0)
    seqs = (101, 102, 105, 106)
    got = [law.step(1.0, (0.0, 0.0), (s - 100) * DT, seq=s).dob.d_hat_l for s in seqs]
    # frames 103 and 104 never arrived: 105 plays the sample due at 105, not the one after 102
    assert got == pytest.approx([0.01, 0.02, 0.05, 0.06])
    assert law.missed_samples == 2


def test_control_law_standard_to_hybrid_keeps_observer_state() -> None:
    """Standard → hybrid at the release keeps the observer (its absorbed offset stays in the
    command, no step); only d̂_l is added. Hybrid → standard stops d̂_l, state kept."""
    cfg = load_config(None)
    law = ControlLaw(cfg.law_config(), builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    plant = _ThrustPlant(hover=0.53)  # hover thrust 0.53: an offset the DOB absorbs
    law.set_dob("standard")
    law.engage(z_m=1.0, xy_m=(0.0, 0.0))
    outs = []
    for k in range(800):
        out = law.step(plant.z, (0.0, 0.0), k * DT)
        outs.append(out)
        if k == 600:
            law.begin_drop(np.zeros(50), "hybrid", k * DT)
        if k == 620:
            law.set_dob("standard")
        plant.step(out.setpoint.thrust_norm)
    d_a = np.array([o.dob.d_hat_a for o in outs])
    thrust = np.array([o.setpoint.thrust_norm for o in outs])
    assert abs(d_a[600]) > 0.005  # the offset absorbed in the hover
    assert np.max(np.abs(np.diff(d_a[595:640]))) < 1e-3
    assert np.max(np.abs(np.diff(thrust[595:640]))) < 1e-3
    assert [o.dob.dob for o in outs[600:603]] == ["standard", "hybrid", "hybrid"]
    assert law.dob_mode == "standard"


def test_control_law_position_mode_shifts_z_setpoint() -> None:
    """Position mode: u_a1 = z_ref, the NED z setpoint is −(z_ref − d̂_a), xy held."""
    cfg = CompanionConfig(control=ControlConfig(mode="position"))
    law = ControlLaw(cfg.law_config(), builtin_position_design(), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.5, y_m=0.25, yaw_deg=30.0)
    law.engage(z_m=1.0, xy_m=(0.5, 0.25))
    law.set_dob("standard")
    out = law.step(1.0, (0.5, 0.25), 0.0)
    assert out.setpoint.mode == "position"
    assert out.setpoint.z_ned_m == pytest.approx(-1.0)
    assert (out.setpoint.x_ned_m, out.setpoint.y_ned_m) == (0.5, -0.25)
    for k in range(1, 50):  # the vehicle sinks 5 cm: the DOB raises the setpoint
        out = law.step(0.95, (0.5, 0.25), k * DT)
    assert out.dob.u_a1 == 1.0
    assert -out.setpoint.z_ned_m > 1.0
    assert out.setpoint.yaw_deg == 30.0


def test_control_law_xy_hold_tilts_toward_target() -> None:
    """Thrust mode: 0.2 m north of target (mocap x) gives nose-down-backwards → positive pitch,
    1 m east-offset within the tilt limit."""
    cfg = load_config(None)
    law = ControlLaw(cfg.law_config(), builtin_thrust_design(hover_thrust=0.5), hover_thrust=0.5)
    law.set_reference(z_ref_m=1.0, x_m=0.0, y_m=0.0, yaw_deg=0.0)
    law.engage(z_m=1.0, xy_m=(0.2, 0.0))
    out = law.step(1.0, (0.2, 0.0), 0.0)
    assert out.setpoint.pitch_deg > 0.0  # must accelerate south: nose up
    law.engage(z_m=1.0, xy_m=(0.0, 5.0))  # 5 m west (mocap y left): accelerate east, roll right
    out = law.step(1.0, (0.0, 5.0), 0.0)
    assert 0.0 < out.setpoint.roll_deg <= cfg.limits.max_tilt_deg + 1e-9


def test_control_law_thrust_design_noise_gain() -> None:
    """Built-in thrust design: 0.5 mm RMS white mocap noise gives < 0.005 RMS in M{z}
    (normalised thrust), Q has unit DC gain, M is stable."""
    from scipy import signal

    d = builtin_thrust_design(hover_thrust=0.5)
    assert d.q.dcgain() == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.abs(np.roots(d.m.den)) < 1.0)
    x = np.random.default_rng(0).normal(0.0, 0.0005, 50_000)
    y = signal.lfilter(d.m.num, d.m.den, x)[1000:]
    assert float(np.std(y)) < 0.005


def test_control_law_design_file_roundtrip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A design file with the thrust mode only; position falls back to the built-in."""
    import json

    d = builtin_thrust_design(hover_thrust=0.45)
    f = tmp_path / "design.json"
    f.write_text(json.dumps({"thrust": {"P_hat": d.p_hat.to_json(), "Q": d.q.to_json()}}))
    loaded = load_design_file(f, "thrust")
    assert loaded is not None
    assert np.allclose(loaded.m.num, d.m.num)
    assert load_design_file(f, "position") is None
    assert design_for_mode("position", hover_thrust=0.5, design_file=f).source == "paper-eq34"
    assert loaded.source.startswith("file:")


def _sim_drop(dob: str, mode: str = "thrust") -> float:
    """Take off with the emulated PX4, engage offboard under the ControlLaw, drop, → L2 (m)."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop

    f = fly_drop(
        DropFlightConfig(
            mass_kg=0.095,
            mode=ActuationMode(mode),
            dob=DobSetting(dob),
            settle_s=5.0,
            record_s=7.8,
        )
    )
    assert f.messages["/telemetry"][-1]["flight_mode"] == "OFFBOARD"
    return float(f.report["l2_m"])


@pytest.mark.parametrize("mode", ["thrust", "position"])
def test_control_law_simvehicle_drop_standard_beats_none(mode: str) -> None:
    """In-process SimVehicle (PX4 flavour), faster than real time: a 0.095 kg drop under the
    standard DOB has a smaller L2 deviation than without a DOB."""
    l2_none = _sim_drop("none", mode)
    l2_std = _sim_drop("standard", mode)
    assert l2_std < l2_none


def test_control_law_numpy_zoh_matches_scipy() -> None:
    """The numpy ZOH of the built-in design equals scipy.signal.cont2discrete (1e-9)."""
    from scipy import signal

    from companion.control.design import _zoh

    for num, den in (([19.6], [0.03, 1.0, 0.0, 0.0]), ([1.0], [2e-4, 0.02, 0.3, 1.0])):
        ref_n, ref_d, _ = signal.cont2discrete((num, den), 0.01, method="zoh")
        got = _zoh(num, den, 0.01)
        assert np.allclose(got.den, ref_d, atol=1e-9)
        assert np.allclose(got.num, np.squeeze(ref_n), atol=1e-12)
