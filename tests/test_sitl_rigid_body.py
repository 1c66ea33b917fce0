"""The opt-in rigid-body plant, its inner loops, and the px4-sih-quadx preset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from sitl.attitude_control import MIX_PITCH, MIX_ROLL, MIX_YAW, InnerLoop, RateGains
from sitl.config import GRAVITY_M_S2, PlantConfig, load_plant_config, resolve_plant_path
from sitl.plant import QuadPlant
from sitl.plant_math import rotate
from sitl.vehicle import SimVehicle

RIGID = {"attitude_model": "rigid_body", "rotor_thrust_max_n": 5.0, "drone_mass_kg": 1.0,
         "thrust_curve_quadratic": 0.0, "drag_coefficient": 0.0,
         "drag_quadratic_coefficient": 0.0, "physics_rate_hz": 2000.0}


def _airborne(cfg: PlantConfig, *, thrust: float) -> QuadPlant:
    """A plant 10 m up, rotors spun up to ``thrust`` (0..1 each)."""
    p = QuadPlant(cfg)
    p.z_m = -10.0
    p.in_contact = False
    p.rotor_state = [thrust] * 4
    p.rotor_cmd = [thrust] * 4
    return p


def test_default_plant_is_not_rigid() -> None:
    """The built-in default airframe keeps the first-order attitude model and truth feed."""
    cfg = PlantConfig()
    assert cfg.attitude_model == "first_order"
    assert cfg.estimator == "truth"
    assert cfg.autopilot_chain == "simple"
    assert not QuadPlant(cfg).rigid


def test_default_flight_is_unchanged() -> None:
    """The default vehicle flies exactly as before the opt-in models were added.

    Reference: the same flight on the parent commit's sitl (50a0d4f), printed with ``repr``.
    """
    ref = {False: (-1.0075947469293283, 0.00360687693984483, 0.5133042378917665, 0.5),
           True: (-0.9853636458442754, 0.0015676851373760232, 0.5133176039102535,
                  0.5350596350240752)}
    for hte, expected in ref.items():
        v = SimVehicle(PlantConfig(payload_mass_kg=0.145), hover_thrust_estimator=hte)
        v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])
        v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
        for i in range(2000):
            if i == 1200:
                v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0])
            v.step(0.01)
        s = v.state()
        got = (s.position_ned_m[2], s.velocity_ned_m_s[2], s.thrust_norm, s.hover_thrust_used)
        assert got == expected


def test_hover_equilibrium() -> None:
    """At the hover command, level, the body neither accelerates nor turns (5 s)."""
    cfg = PlantConfig(**RIGID)
    u_hover = cfg.drone_mass_kg * GRAVITY_M_S2 / cfg.max_thrust_n
    p = _airborne(cfg, thrust=u_hover)
    p.set_command(thrust_norm=u_hover, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    p.advance(10000)
    assert abs(p.z_m + 10.0) < 1e-6
    assert abs(p.vz_m_s) < 1e-6
    assert max(abs(c) for c in p.rates_rad_s) < 1e-9
    assert abs(p.thrust_n - cfg.drone_mass_kg * GRAVITY_M_S2) < 1e-9


def test_mixer_torque_signs_match_the_rotor_layout() -> None:
    """A positive normalised roll/pitch/yaw torque gives a positive body torque on that axis
    and none on the others."""
    cfg = PlantConfig(**RIGID)
    for axis, column in enumerate((MIX_ROLL, MIX_PITCH, MIX_YAW)):
        u = [0.5 + 0.1 * c for c in column]
        f = u  # thrust_curve_quadratic = 0: thrust fraction = command
        t_rot = cfg.max_thrust_n / 4.0
        tau = (cfg.arm_length_m * t_rot * (-f[0] + f[1] + f[2] - f[3]),
               cfg.arm_length_m * t_rot * (f[0] - f[1] + f[2] - f[3]),
               cfg.rotor_yaw_torque_max_n_m * (f[0] + f[1] - f[2] - f[3]))
        assert tau[axis] > 0.0
        assert all(abs(tau[k]) < 1e-12 for k in range(3) if k != axis)


def test_mixer_keeps_commands_in_range_and_thrust_curve_is_inverted() -> None:
    """Saturating torques stay within 0..1; THR_MDL_FAC inverts f(u) = (1-k)u + ku²."""
    ctl = InnerLoop(RateGains.px4_default(), rate_hz=400.0)
    u = ctl.mix((1.0, 1.0, 1.0), 0.9)
    assert all(0.0 <= c <= 1.0 for c in u)
    gains = RateGains.px4_default()
    gains.thr_mdl_fac = 0.3
    ctl.set_gains(gains)
    (c, *_rest) = ctl.mix((0.0, 0.0, 0.0), 0.4)
    assert (1.0 - 0.3) * c + 0.3 * c * c == pytest.approx(0.4, abs=1e-12)


def test_torque_free_rotation_conserves_momentum_and_energy() -> None:
    """Rotors off, no damping, asymmetric inertia: world angular momentum and rotational energy
    stay constant while the body tumbles (2 s at 2 kHz, semi-implicit Euler)."""
    cfg = PlantConfig(**{**RIGID, "angular_damping_n_m_s": 0.0, "inertia_xx_kg_m2": 0.02,
                         "inertia_yy_kg_m2": 0.03, "inertia_zz_kg_m2": 0.05})
    p = _airborne(cfg, thrust=0.0)
    p.z_m = -1000.0
    p.rates_rad_s = (2.0, 1.0, 0.5)
    inertia = (cfg.inertia_xx_kg_m2, cfg.inertia_yy_kg_m2, cfg.inertia_zz_kg_m2)

    def invariants() -> tuple[np.ndarray, float]:
        w = p.rates_rad_s
        h_body = (inertia[0] * w[0], inertia[1] * w[1], inertia[2] * w[2])
        energy = 0.5 * sum(i * c * c for i, c in zip(inertia, w, strict=True))
        return np.array(rotate(p.q, h_body)), energy

    h0, e0 = invariants()
    p.advance(4000)
    h1, e1 = invariants()
    assert max(abs(c) for c in p.rates_rad_s) > 0.1  # it did rotate
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 0.01
    assert abs(e1 - e0) / e0 < 0.01
    # free fall: gravity only (drag 0)
    assert p.vz_m_s == pytest.approx(GRAVITY_M_S2 * 2.0, rel=1e-3)


def _roll_loop_reference(cfg: PlantConfig, gains: RateGains, t_s: np.ndarray,
                         step_rad: float) -> np.ndarray:
    """Linear continuous model of the roll loop, simulated with scipy.signal.lsim.

    States: roll φ, rate p, lagged normalised torque τ_l (motor lag), gyro low-pass p_f, its
    derivative low-pass d_f, rate integrator i. Torque gain of the mixer + rotors:
    G = 4·(1/√2)·L·T_rotor N·m per unit normalised torque. Small-angle attitude law
    p_sp = P_att·(φ_sp − φ).
    """
    jxx, kw = cfg.inertia_xx_kg_m2, cfg.angular_damping_n_m_s
    g_tau = 4.0 / math.sqrt(2.0) * cfg.arm_length_m * cfg.max_thrust_n / 4.0
    tm = cfg.motor_time_constant_s
    wg = 2.0 * math.pi * gains.gyro_cutoff_hz
    wd = 2.0 * math.pi * gains.dgyro_cutoff_hz
    kp, ki, kd, kk = gains.rate_p[0], gains.rate_i[0], gains.rate_d[0], gains.rate_k[0]
    pa = gains.att_p[0]
    # x = [φ, p, τ_l, p_f, d_f, i]; p_f' = wg (p − p_f); d_f' = wd (p_f' − d_f)
    # e = pa (φ_sp − φ) − p_f ; τ_cmd = kk (kp e + i − kd d_f); τ_l' = (τ_cmd − τ_l)/tm
    a = np.zeros((6, 6))
    b = np.zeros((6, 1))
    a[0, 1] = 1.0
    a[1, 1] = -kw / jxx
    a[1, 2] = g_tau / jxx
    a[3, 1], a[3, 3] = wg, -wg
    a[4, 1], a[4, 3], a[4, 4] = wd * wg, -wd * wg, -wd
    # τ_cmd row: kk*(kp*(pa*(r − φ) − p_f) + i − kd*d_f)
    tau_row = np.array([-kk * kp * pa, 0.0, 0.0, -kk * kp, -kk * kd, kk])
    a[2] = tau_row / tm
    a[2, 2] -= 1.0 / tm
    b[2, 0] = kk * kp * pa / tm
    a[5] = ki * np.array([-pa, 0.0, 0.0, -1.0, 0.0, 0.0])
    b[5, 0] = ki * pa
    sys_ = signal.StateSpace(a, b, np.array([[1.0, 0, 0, 0, 0, 0]]), np.zeros((1, 1)))
    _, y, _ = signal.lsim(sys_, np.full_like(t_s, step_rad), t_s)
    return np.asarray(y)


def test_roll_step_matches_linear_reference() -> None:
    """A 3° roll step through attitude P + rate PID + mixer + rotors + rigid body follows the
    linear continuous model of the same loop (scipy.signal.lsim) within 3 % of the step (0.8 %
    measured; halving the inertia or doubling the motor lag in the reference gives 14–18 %);
    the differences are the 400 Hz sampling and the motors' nonlinearity at the edges."""
    cfg = PlantConfig(**RIGID)
    u_hover = cfg.drone_mass_kg * GRAVITY_M_S2 / cfg.max_thrust_n
    p = _airborne(cfg, thrust=u_hover)
    step = math.radians(3.0)
    p.set_command(thrust_norm=u_hover, roll_rad=step, pitch_rad=0.0, yaw_rad=0.0)
    t = np.arange(1, 1201) * 0.001  # 1.2 s, sampled every 1 ms
    roll = []
    for _ in t:
        p.advance(2)
        roll.append(p.roll_rad)
    ref = _roll_loop_reference(cfg, RateGains.px4_default(), t, step)
    err = np.max(np.abs(np.array(roll) - ref))
    assert err < 0.03 * step, f"max error {math.degrees(err):.3f}°"
    assert abs(roll[-1] - step) < 0.02 * step  # settled on the setpoint
    assert abs(p.pitch_rad) < 1e-3
    assert abs(p.yaw_rad) < 1e-3


def test_preset_loads_by_name_and_file() -> None:
    """``px4-sih-quadx`` resolves to the preset file; SIH's numbers are in it."""
    path = resolve_plant_path("px4-sih-quadx")
    assert path.name == "px4-sih-quadx.toml"
    cfg = load_plant_config(path)
    assert cfg == load_plant_config("px4-sih-quadx")
    assert cfg.max_thrust_n == pytest.approx(20.0)
    assert cfg.drone_mass_kg == 1.0
    assert cfg.motor_time_constant_s == 0.05
    assert cfg.drag_coefficient == 1.0
    assert cfg.arm_length_m == 0.2
    assert cfg.inertia_xx_kg_m2 == 0.025
    assert (cfg.attitude_model, cfg.estimator, cfg.autopilot_chain) == (
        "rigid_body", "height_filter", "px4")


def test_vision_preset_differs_only_in_the_estimator() -> None:
    """``px4-sih-quadx-vision`` is the same airframe and autopilot with a mocap-fed estimator."""
    gps = load_plant_config("px4-sih-quadx")
    vision = load_plant_config("px4-sih-quadx-vision")
    diff = {k for k, v in gps.model_dump().items() if vision.model_dump()[k] != v}
    assert diff
    assert all(k.startswith("est_") for k in diff)


def test_sitl_cli_accepts_the_preset_name() -> None:
    """``python -m sitl --plant px4-sih-quadx`` parses and loads the preset."""
    from sitl.__main__ import build_parser

    args = build_parser().parse_args(["--plant", "px4-sih-quadx"])
    assert load_plant_config(args.plant).attitude_model == "rigid_body"


def test_preset_takes_off_and_holds() -> None:
    """The preset vehicle takes off to 1 m (its own estimate) and holds level in PX4 hold."""
    cfg = load_plant_config("px4-sih-quadx")
    v = SimVehicle(cfg)
    assert "MC_ROLLRATE_P" in v.params
    assert v.params.get("MPC_USE_HTE") == 1
    v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(15.0)
    s = v.state()
    assert s.flight_mode == "hold"
    assert not s.in_contact
    est_alt = -v.autopilot.nav_position()[2]
    assert abs(est_alt - 1.0) < 0.15
    assert abs(math.degrees(s.roll_rad)) < 2.0
    assert abs(math.degrees(s.pitch_rad)) < 2.0


def test_preset_hte_converges_after_a_mass_change() -> None:
    """In hold, the hover-thrust estimate settles on the true hover thrust with the payload,
    trips at the release and re-converges to the empty vehicle's hover thrust."""
    cfg = load_plant_config("px4-sih-quadx").model_copy(
        update={"payload_mass_kg": 0.145, "est_height_noise_m": 0.05,
                "est_bias_std_m": 0.0, "est_accel_noise_m_s2": 0.0})
    v = SimVehicle(cfg)
    v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    v.step(30.0)
    hte = v.autopilot.hte
    assert hte.valid
    assert hte.output() == pytest.approx(v.hover_thrust_true(), abs=0.01)  # 0.5615
    v.autopilot.schedule_release("test")
    v.step(2.0)
    assert abs(hte.test_ratio_lpf) > 0.0
    v.step(90.0)
    assert v.hover_thrust_true() == pytest.approx(0.4903, abs=1e-3)
    assert hte.output() == pytest.approx(v.hover_thrust_true(), abs=0.01)
    assert abs(v.state().position_ned_m[2] + 1.0) < 0.2
