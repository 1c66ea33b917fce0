"""Identification of P̂: the excitations, the bounded injection, ARX on synthetic data, the
in-process identification flight against the plant's true discrete P (scipy), and
``companion identify`` writing a design file that the daemon refuses in the other mode."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from companion.cli import identify as identify_cli
from companion.config import load_config
from companion.control.design import design_for_mode, load_design_file
from companion.control.excitation import ExcitationConfig, excitation_signal
from companion.control.law import ControlLaw
from companion.control.rls import fit_arx_segments
from companion.errors import ConfigError
from companion.experiment.identify import excitations_from_log, fly_excitation
from companion.flight.sequencer import FlightSequencer
from companion.flight.vehicle import Frame
from companion.flightlog import read_flight_log
from companion.wire.mission import (
    ActuationMode,
    DobSetting,
    ReplyCode,
    RequestRefusedError,
    validate_request,
)
from companion.wire.pose import Pose
from sitl.config import GRAVITY_M_S2, PlantConfig
from sitl.plant import thrust_norm_for_fraction

#: The identified P̂ must match the true P within this over 0.1–5 Hz: magnitude ratio within
#: ±10 %, phase within ±12°.
MAG_TOL = 0.10
PHASE_TOL_DEG = 12.0


@pytest.mark.parametrize("kind", ["prbs", "multisine", "chirp"])
def test_identify_excitation_is_bounded_and_sized(kind: str) -> None:
    """Every excitation has duration/Ts samples, stays within ±amplitude and reaches it."""
    r = excitation_signal(
        ExcitationConfig(signal=kind, amplitude=0.04, duration_s=20.0), "thrust", 0.01
    )  # type: ignore[arg-type]
    assert r.size == 2000
    assert float(np.max(np.abs(r))) == pytest.approx(0.04, rel=1e-9)
    assert abs(float(np.mean(r))) < 0.01


def test_identify_excitation_refuses_bad_arguments() -> None:
    """A zero or non-finite amplitude or a band above Nyquist is refused."""
    with pytest.raises(ValueError, match="amplitude"):
        excitation_signal(ExcitationConfig(amplitude=0.0), "thrust", 0.01)
    with pytest.raises(ValueError, match="amplitude"):
        excitation_signal(ExcitationConfig(amplitude=math.nan), "thrust", 0.01)
    with pytest.raises(ValueError, match="Nyquist"):
        excitation_signal(ExcitationConfig(signal="multisine", chirp_f1_hz=80.0), "thrust", 0.01)


def test_identify_arx_recovers_a_known_tf_from_several_records() -> None:
    """ARX over two records of a known 2-pole, 2-zero, 1-delay tf recovers its coefficients
    (noise-free: to 1e-6; with output noise through the model's own noise path: to 1e-2)."""
    b, a = [0.0, 0.4958, -0.4827], [1.0, -1.408, 0.4215]  # the paper's eq. (34) P̂
    rng = np.random.default_rng(3)
    segs = []
    for n in (1500, 900):
        u = rng.choice([-1.0, 1.0], n)
        segs.append((u, signal.lfilter(b, a, u)))
    m = fit_arx_segments(segs, 2, 2, 1)
    assert np.allclose(m.a, a[1:], atol=1e-6)
    assert np.allclose(m.b, b[1:], atol=1e-6)
    noisy = [(u, y + signal.lfilter([1.0], a, 0.01 * rng.standard_normal(y.size))) for u, y in segs]
    m = fit_arx_segments(noisy, 2, 2, 1)
    assert np.allclose(m.a, a[1:], atol=1e-2)
    assert np.allclose(m.b, b[1:], atol=1e-2)


def _frame(k: int, z_m: float) -> Frame:
    pose = Pose(seq=k, t_us=k * 10_000, x_m=0.0, y_m=0.0, z_m=z_m, qw=1.0, qx=0.0, qy=0.0, qz=0.0)
    return Frame(pose=pose, t_s=k * 0.01)


class _Vehicle:
    hover_thrust = 0.5

    def __init__(self) -> None:
        self.thrust: list[float] = []

    def commanded_thrust(self) -> float | None:
        return 0.5

    def send_setpoint(self, sp: object) -> None:
        self.thrust.append(sp.thrust_norm)  # type: ignore[attr-defined]

    def forward_pose(self, pose: Pose) -> None:
        pass

    def request_offboard(self) -> None:
        pass

    def in_offboard(self) -> bool:
        return True

    def release_payload(self) -> None:
        pass


def test_identify_injection_stops_beyond_the_excursion_bound() -> None:
    """The injection stops at the first frame more than max_excursion_m from the reference;
    the status says why and the command is back to the law's own."""
    cfg = load_config(None)
    law = ControlLaw(
        cfg.law_config(), design_for_mode("thrust", hover_thrust=0.5), hover_thrust=0.5
    )
    v = _Vehicle()
    seq = FlightSequencer(law=law, vehicle=v)
    seq.engage(z_ref_m=1.0, pose=_frame(0, 1.0).pose, t_s=0.0, dob=DobSetting.STANDARD)
    seq.inject(np.full(100, 0.05), max_excursion_m=0.1)
    for k, z in enumerate([1.0, 1.02, 1.05, 1.09, 1.11, 1.12], start=1):
        seq.step([_frame(k, z)])
    st = seq.injection
    assert st is not None
    assert st.done
    assert st.samples == 4
    assert st.aborted is not None
    assert "excursion 0.110 m" in st.aborted
    assert st.excursion_m == pytest.approx(0.11)
    assert len(seq.injected) == 4
    assert seq.stop_injection("again") is False


def test_identify_request_validation() -> None:
    """identify requests: defaults are None; an amplitude > 1 or an unknown signal is refused
    ``invalid_argument``."""
    req = validate_request("identify", {"v": 1, "cmd": "identify"})
    assert req.duration_s is None
    assert req.amplitude is None
    for bad in ({"amplitude": 2.0}, {"signal": "chirp"}, {"duration_s": -1.0}):
        with pytest.raises(RequestRefusedError) as exc:
            validate_request("identify", {"v": 1, "cmd": "identify", **bad})
        assert exc.value.code == ReplyCode.INVALID_ARGUMENT


def _true_thrust_p(plant: PlantConfig, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The SITL's thrust-mode P (thrust deviation → altitude, linearised at hover, z up) as a
    discrete tf in powers of z⁻¹: rotor lag τ, thrust slope T_max·f'(u₀)/m, linear drag
    c₁/m, ZOH at Ts, and one sample of measurement delay (the 5 ms mocap latency delivers a
    frame at the next control step)."""
    m = plant.drone_mass_kg
    k = plant.thrust_curve_quadratic
    u0 = thrust_norm_for_fraction(m * GRAVITY_M_S2 / plant.max_thrust_n, k)
    gain = plant.max_thrust_n * ((1.0 - k) + 2.0 * k * u0) / m
    tau, c = plant.motor_time_constant_s, plant.drag_coefficient / m
    num_s = [gain]
    den_s = np.polymul([tau, 1.0], [1.0, c, 0.0])
    num_d, den_d, _ = signal.cont2discrete((num_s, den_s), dt_s, method="zoh")
    num = np.r_[0.0, np.ravel(num_d)]  # × z⁻¹
    den = np.r_[np.ravel(den_d), 0.0]
    return num, den


def _fly_and_identify(tmp_path: Path, mode: str, dob: str) -> tuple[Path, dict[str, object]]:
    log = tmp_path / f"ident-{mode}.mcap"
    fly_excitation(
        PlantConfig(),
        mode=ActuationMode(mode),
        dob=DobSetting(dob),
        config=ExcitationConfig(duration_s=30.0, seed=1),
        log_path=log,
    )
    doc, _ = identify_cli.identify_logs([log])
    return log, doc


def test_identify_thrust_p_hat_matches_the_true_plant(tmp_path: Path) -> None:
    """From an in-process identification flight (standard DOB on, 30 s PRBS) the identified
    P̂ matches the plant's true discrete P (scipy ZOH) within ±10 % in magnitude and ±12° in
    phase over 0.1–5 Hz."""
    _, doc = _fly_and_identify(tmp_path, "thrust", "standard")
    p_hat = doc["thrust"]["P_hat"]  # type: ignore[index]
    num, den = _true_thrust_p(PlantConfig(), 0.01)
    f_hz = np.geomspace(0.1, 5.0, 60)
    w = 2.0 * math.pi * f_hz * 0.01
    _, h_true = signal.freqz(num, den, worN=w)
    _, h_hat = signal.freqz(p_hat["num"], p_hat["den"], worN=w)
    ratio = h_hat / h_true
    mag_err = np.abs(np.abs(ratio) - 1.0)
    phase_err = np.abs(np.degrees(np.angle(ratio)))
    assert float(np.max(mag_err)) < MAG_TOL, (float(np.max(mag_err)), f_hz[np.argmax(mag_err)])
    assert float(np.max(phase_err)) < PHASE_TOL_DEG, float(np.max(phase_err))


def test_identify_the_dob_does_not_cancel_the_excitation(tmp_path: Path) -> None:
    """With the standard DOB running, the excitation is its known input: the logged d̂_a stays
    far below the excitation (if the DOB saw r as a disturbance, d̂_a would follow −r below
    Q's cut-off and cancel it)."""
    log = tmp_path / "dob.mcap"
    fly_excitation(
        PlantConfig(),
        dob=DobSetting.STANDARD,
        config=ExcitationConfig(duration_s=10.0, prbs_max_hold=60),
        log_path=log,
    )
    flog = read_flight_log(log)
    ex = flog["/excitation"]
    t0, t1 = ex[0][0], ex[-1][0]
    d = np.array([m["d_hat_a"] for t, m in flog["/dob"] if t0 <= t <= t1])
    r = np.array([m["r"] for _, m in ex])
    assert {m["dob"] for t, m in flog["/dob"] if t0 <= t <= t1} == {"standard"}
    assert np.sqrt(np.mean(d**2)) < 0.2 * np.sqrt(np.mean(r**2))


def test_identify_cli_design_file_and_mode_refusal(tmp_path: Path) -> None:
    """``companion identify`` writes a format-2 design file (mode, Ts, hover thrust, content
    hash) that loads in its mode; the other mode, another sample time or an edited coefficient
    is refused with ConfigError."""
    log = tmp_path / "ident.mcap"
    fly_excitation(PlantConfig(), config=ExcitationConfig(duration_s=20.0), log_path=log)
    out, rep = tmp_path / "design.json", tmp_path / "report.json"
    args = argparse.Namespace(
        logs=[log], out=out, json=rep, config=None, vaf_tolerance=0.1, force=False
    )
    assert identify_cli.run(args) == 0
    doc = json.loads(out.read_text())
    assert {"format", "mode", "sample_time_s", "hover_thrust", "content_hash", "thrust"} <= set(doc)
    assert doc["mode"] == "thrust"
    assert doc["hover_thrust"] == pytest.approx(0.5)
    assert doc["sources"][0]["samples"] == 2000
    assert json.loads(rep.read_text())["checks_summary"]
    d = load_design_file(out, ActuationMode.THRUST, dt_s=0.01)
    assert d is not None
    assert d.content_hash == doc["content_hash"]
    with pytest.raises(ConfigError, match="made for the thrust mode"):
        design_for_mode(ActuationMode.POSITION, hover_thrust=0.5, design_file=out)
    with pytest.raises(ConfigError, match="sample time"):
        load_design_file(out, ActuationMode.THRUST, dt_s=0.02)
    doc["thrust"]["P_hat"]["num"][-1] *= 1.01
    out.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="content_hash"):
        load_design_file(out, ActuationMode.THRUST)


def test_identify_cli_refuses_a_log_without_excitation(tmp_path: Path) -> None:
    """A flight log without an excitation is refused (exit 2), nothing is written."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop

    log = tmp_path / "drop.mcap"
    fly_drop(DropFlightConfig(mass_kg=0.095, dob=DobSetting.STANDARD, record_s=8.2), log_path=log)
    with pytest.raises(ValueError, match="no /excitation"):
        excitations_from_log(log)
    args = argparse.Namespace(
        logs=[log], out=tmp_path / "d.json", json=None, config=None, vaf_tolerance=0.1, force=False
    )
    assert identify_cli.run(args) == 2
    assert not (tmp_path / "d.json").exists()
