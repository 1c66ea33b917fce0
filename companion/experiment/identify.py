"""Step 1: identify P̂ from an excitation flight in the in-process SITL (paper section 4.1).

Excitation flight (:func:`fly_excitation`)
    The vehicle takes off, the daemon's :class:`~companion.control.law.ControlLaw`
    takes over (baseline C, **DOB off**) and hovers; then an excitation ``r(k)`` is added on the
    DOB's injection channel ``u`` (thrust mode: normalised collective-thrust deviation; position
    mode: the altitude setpoint, m) — exactly where the DOB's ``−d̂_a`` enters, so P̂ is the
    map the DOB sees (ARCHITECTURE.md, "Signals of the DOB"). ``r`` is a PRBS (random ±amplitude
    held for 1..``prbs_max_hold`` samples, seeded) or a logarithmic chirp. Logged per mocap
    sample: ``u = u_a2 + r`` (what was applied) and the measured altitude ``z`` — only what the
    daemon can see.

Identification (:func:`identify`)
    ARX models ``A(z⁻¹) z = z^{-nk} B(z⁻¹) u`` are fitted by recursive least squares
    (:func:`companion.control.rls.fit_arx`) on the first ``1 − holdout_fraction`` of the record.
    Plain ARX (equation error) is biased by mocap noise once ``A`` holds a double integrator
    (the noise is differentiated twice), so the fit is the iterated pre-filtered ARX of
    Steiglitz and McBride: both signals are filtered by ``F(z)/Â(z)`` (F a 2nd-order
    Butterworth low pass at ``prefilter_hz``; Â the previous iterate with any unstable root
    mirrored into the unit circle) and the ARX refitted, ``sm_iterations`` times. The
    equation error then approximates the output error.

    Order selection: every ``(na, nb, nk)`` candidate is scored by the VAF (%) on the held-out
    tail of a *closed-loop* simulation driven by the recorded excitation: ``z = P̂{u}``,
    ``u = C{z_ref − z} + r`` with the known baseline C in thrust mode (the open-loop map has
    integrators, so a free-run open-loop simulation would drift) and ``u = u_a1 + r`` with
    C = 0 in position mode (the autopilot's loop is inside P). The best VAF wins; models within
    ``vaf_tolerance`` points of it are considered equal and the one with fewest parameters is
    taken.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy import signal

from companion.config import CompanionConfig
from companion.control.baseline import AltitudeController, AltitudeGains
from companion.control.design import TfCoeffs, design_for_mode
from companion.control.excitation import ExcitationConfig, excitation_signal
from companion.control.law import ControlLaw
from companion.control.lti import DiscreteTF
from companion.control.rls import ArxModel, fit_arx_segments, vaf
from companion.errors import DesignError
from companion.flight.sequencer import Phase
from companion.flight.sim import SimFlight, SimRecorder
from companion.flight.vehicle import Frame
from companion.wire.mission import ActuationMode, DobSetting
from sitl.config import PlantConfig
from sitl.vehicle import SimVehicle

__all__ = [
    "DEFAULT_ORDERS",
    "MIN_RECORD_SAMPLES",
    "ORDER_GRID",
    "ExcitationConfig",
    "ExcitationRecord",
    "Identification",
    "LoggedExcitation",
    "baseline_lti",
    "closed_loop_response",
    "excitation_signal",
    "excitations_from_log",
    "fly_excitation",
    "identify",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

#: Candidate ARX orders (na, nb, nk).
DEFAULT_ORDERS: tuple[tuple[int, int, int], ...] = (
    (1, 1, 1),
    (1, 2, 1),
    (2, 1, 1),
    (2, 2, 1),
    (2, 2, 2),
    (2, 3, 1),
    (2, 3, 2),
    (3, 2, 1),
    (3, 3, 1),
    (3, 3, 2),
)


#: The order grid of ``companion identify``: 1–4 poles, 1–4 numerator coefficients, an input
#: delay of 1–2 samples.
ORDER_GRID: tuple[tuple[int, int, int], ...] = tuple(
    (na, nb, nk) for na in range(1, 5) for nb in range(1, 5) for nk in (1, 2)
)


@dataclass(slots=True)
class ExcitationRecord:
    """Per-sample record of the excitation: applied u, measured z (m), excitation r, u_a1."""

    mode: ActuationMode
    dt_s: float
    hover_thrust: float
    u: FloatArray
    z_m: FloatArray
    r: FloatArray
    u_a1: FloatArray
    wall_time_s: float = 0.0

    def to_npz(self) -> dict[str, Any]:
        """Arrays for ``numpy.savez``."""
        return {
            "mode": np.array(self.mode),
            "dt_s": np.array(self.dt_s),
            "hover_thrust": np.array(self.hover_thrust),
            "u": self.u,
            "z_m": self.z_m,
            "r": self.r,
            "u_a1": self.u_a1,
        }

    @classmethod
    def from_npz(cls, data: Any) -> ExcitationRecord:
        """Inverse of :meth:`to_npz` (``data`` as returned by ``numpy.load``)."""
        mode = str(data["mode"])
        if mode not in ("thrust", "position"):
            raise ValueError(f"bad mode {mode!r} in excitation record")
        return cls(
            mode=ActuationMode.THRUST if mode == "thrust" else ActuationMode.POSITION,
            dt_s=float(data["dt_s"]),
            hover_thrust=float(data["hover_thrust"]),
            u=np.asarray(data["u"], dtype=float),
            z_m=np.asarray(data["z_m"], dtype=float),
            r=np.asarray(data["r"], dtype=float),
            u_a1=np.asarray(data["u_a1"], dtype=float),
        )


@dataclass(slots=True)
class Identification:
    """Identified P̂ (powers of z⁻¹), the chosen order, per-candidate held-out VAF (%)."""

    p_hat: TfCoeffs
    order: tuple[int, int, int]
    holdout_vaf: dict[str, float]
    vaf_percent: float
    mode: ActuationMode
    dt_s: float
    notes: list[str] = field(default_factory=list)
    #: The nominal DOB loop (P = P̂, this mode's Q, M the stable inverse) is stable.
    dob_loop_stable: bool = True

    def to_json(self) -> dict[str, Any]:
        """JSON-ready summary (the report's ``design.identification``)."""
        return {
            "dob_loop_stable": self.dob_loop_stable,
            "P_hat": self.p_hat.to_json(),
            "order": {"na": self.order[0], "nb": self.order[1], "nk": self.order[2]},
            "holdout_vaf_percent": self.vaf_percent,
            "candidates_vaf_percent": dict(self.holdout_vaf),
            "mode": self.mode,
            "sample_time_s": self.dt_s,
            "notes": list(self.notes),
        }


def fly_excitation(
    plant: PlantConfig,
    *,
    mode: ActuationMode = ActuationMode.THRUST,
    companion: CompanionConfig | None = None,
    config: ExcitationConfig | None = None,
    dob: DobSetting = DobSetting.NONE,
    log_path: Path | None = None,
) -> ExcitationRecord:
    """Fly the excitation (module docstring) in-process, faster than real time, on the PX4
    flavour of the SITL, through the flight sequencer (as the drop flights). ``dob``: the DOB
    that runs through the hover and the excitation (the built-in design of the mode).
    ``log_path``: also write the flight log the daemon's ``identify`` writes (``/excitation``
    samples between the ``identify`` events), which ``companion identify`` reads."""
    cfg = config or ExcitationConfig()
    wall0 = time.monotonic()
    comp = companion or CompanionConfig()
    comp = comp.model_copy(
        update={
            "control": comp.control.model_copy(
                update={"mode": ActuationMode(mode), "dob": DobSetting(dob)}
            )
        }
    )
    v = SimVehicle(plant, autopilot="px4")
    hover = float(v.params.get("MPC_THR_HOVER"))
    dt = comp.control.sample_time_s
    law = ControlLaw(
        comp.law_config(), design_for_mode(mode, hover_thrust=hover, dt_s=dt), hover_thrust=hover
    )
    r = excitation_signal(cfg, mode, dt)

    def engage(t_s: float, frames: list[Frame]) -> bool:
        if not frames:
            return False
        seq.engage(z_ref_m=cfg.hover_alt_m, pose=frames[-1].pose, t_s=t_s, dob=DobSetting(dob))
        return True

    def excite(t_s: float, frames: list[Frame]) -> bool:
        if seq.recorder is not None:
            seq.recorder.excitation_start(  # type: ignore[attr-defined]  # a FlightRecorder
                t_s,
                mode=str(mode),
                signal=cfg.signal,
                amplitude=float(np.max(np.abs(r))),
                duration_s=cfg.duration_s,
                samples=int(r.size),
                sample_time_s=dt,
                hover_thrust=hover,
                dob=str(dob),
                z_ref_m=law.z_ref_m,
                max_excursion_m=None,
                seed=cfg.seed,
            )
        seq.inject(r)
        return True

    def on_phase(phase: Phase, t_s: float) -> None:
        if phase is Phase.SWITCHING:
            sim.at(t_s + cfg.lead_s, excite)

    recorder = (
        None
        if log_path is None
        else SimRecorder(log_path, config_snapshot=comp.model_dump(mode="json"))
    )
    sim = SimFlight(vehicle=v, law=law, on_phase=on_phase, recorder=recorder)
    seq = sim.sequencer
    sim.take_off(cfg.hover_alt_m)
    sim.at(cfg.takeoff_s, engage)
    try:
        sim.run(
            lambda t: seq.injection_done,
            max_t_s=cfg.takeoff_s + cfg.lead_s + cfg.duration_s + 30.0,
            what="excitation flight",
        )
        st = seq.injection
        if seq.recorder is not None and st is not None:
            seq.recorder.excitation_end(  # type: ignore[attr-defined]  # a FlightRecorder
                v.time_s, samples=st.samples, max_excursion_m=st.excursion_m, aborted=st.aborted
            )
    finally:
        if recorder is not None:
            recorder.close()
    a = np.asarray(seq.injected, dtype=float)
    rec = ExcitationRecord(
        mode=mode,
        dt_s=dt,
        hover_thrust=hover,
        u=a[:, 0],
        z_m=a[:, 1],
        r=a[:, 2],
        u_a1=a[:, 3],
        wall_time_s=time.monotonic() - wall0,
    )
    _LOG.info(
        "excitation flight (%s, %s, %.0f s) in %.2f s wall",
        mode,
        cfg.signal,
        cfg.duration_s,
        rec.wall_time_s,
    )
    return rec


#: Excitations shorter than this are not identified (too few samples for the fit and the
#: held-out validation), samples.
MIN_RECORD_SAMPLES = 500


@dataclass(slots=True)
class LoggedExcitation:
    """One excitation read back from a flight log: the record, where it came from, and what
    the log says about it (the ``identify`` events; the mean commanded thrust)."""

    record: ExcitationRecord
    path: str
    start: dict[str, Any]
    end: dict[str, Any]
    #: Mean commanded collective thrust over the excitation (thrust mode), normalised.
    hover_thrust_measured: float | None
    #: Frames lost inside the excitation (gaps in the mocap ``seq``).
    missed_samples: int


def _setting(config: dict[str, Any], section: str, key: str) -> Any:
    sec = config.get(section)
    return sec.get(key) if isinstance(sec, dict) else None


def excitations_from_log(path: Path) -> list[LoggedExcitation]:
    """Every excitation of a flight log of the daemon (``python -m mission identify``) or of
    an in-process flight: the ``/excitation`` samples between an ``identify`` ``start`` event
    and the next one (its mode, sample time and hover thrust from that event, else from the
    log's ``/config``). Raises ``ValueError`` when the log holds no excitation."""
    from companion.flightlog import read_flight_log

    log = read_flight_log(Path(path))
    rows = [m for _, m in log.get("/excitation", [])]
    if not rows:
        raise ValueError(f"{path}: no /excitation samples (not an identification flight log)")
    events = [m for _, m in log.get("/event", [])]
    starts = [e for e in events if e.get("kind") == "identify" and e.get("action") == "start"]
    ends = [e for e in events if e.get("kind") == "identify" and e.get("action") == "end"]
    started = [e for e in events if e.get("kind") == "start"]
    cfg = log.config
    bounds = [float(e["t_s"]) for e in starts] or [-math.inf]
    out: list[LoggedExcitation] = []
    for i, t0 in enumerate(bounds):
        t1 = bounds[i + 1] if i + 1 < len(bounds) else math.inf
        seg = [r for r in rows if t0 <= float(r["t_s"]) < t1]
        if not seg:
            continue
        start = starts[i] if starts else {}
        end = next((e for e in ends if t0 <= float(e["t_s"]) < t1), {})
        mode = start.get("mode") or _setting(cfg, "control", "mode") or "thrust"
        if mode not in ("thrust", "position"):
            raise ValueError(f"{path}: unknown actuation mode {mode!r}")
        dt_s = start.get("sample_time_s") or _setting(cfg, "control", "sample_time_s") or 0.01
        hover = start.get("hover_thrust")
        if hover is None and started:
            hover = started[0].get("hover_thrust")
        if hover is None:
            raise ValueError(f"{path}: the log does not say the hover thrust the daemon used")
        col = {k: np.array([float(r[k]) for r in seg]) for k in ("u", "z_m", "r", "u_a1")}
        seqs = [int(r["seq"]) for r in seg if r.get("seq") is not None]
        missed = sum(max(0, ((b - a) & 0xFFFFFFFF) - 1) for a, b in itertools.pairwise(seqs))
        thrust = None
        if mode == "thrust":
            lo, hi = float(seg[0]["t_s"]), float(seg[-1]["t_s"])
            vals = [
                float(m["thrust_norm"])
                for t, m in log.get("/setpoint", [])
                if lo <= t <= hi and isinstance(m.get("thrust_norm"), int | float)
            ]
            thrust = float(np.mean(vals)) if vals else None
        rec = ExcitationRecord(
            mode=ActuationMode(mode),
            dt_s=float(dt_s),
            hover_thrust=float(hover),
            u=col["u"],
            z_m=col["z_m"],
            r=col["r"],
            u_a1=col["u_a1"],
        )
        out.append(LoggedExcitation(rec, str(path), start, end, thrust, missed))
    return out


def baseline_lti(
    mode: ActuationMode, hover_thrust: float, dt_s: float, companion: CompanionConfig | None = None
) -> DiscreteTF | None:
    """C of the design: the daemon's altitude controller (thrust) or ``None`` (position)."""
    if mode == "position":
        return None
    lim = (companion or CompanionConfig()).limits
    gains = AltitudeGains(
        MPC_THR_HOVER=hover_thrust, MPC_THR_MIN=lim.thrust_min, MPC_THR_MAX=lim.thrust_max
    )
    return AltitudeController(gains, dt_s=dt_s).lti()


def design_q(
    mode: ActuationMode, hover_thrust: float, dt_s: float, companion: CompanionConfig | None = None
) -> TfCoeffs:
    """The DOB's Q for a P̂ identified in ``mode``: 1/(τs+1)³ at the config's
    ``control.thrust_q_cutoff_hz`` / ``control.position_q_cutoff_hz`` (the paper's first-order
    Q, −3 dB at 17 Hz, made the position-mode DOB oscillate on the SITL: its M = Q·P̂⁻¹ has
    a high-frequency gain of ~100 where the identified autopilot loop is least accurate)."""
    from companion.control.design import lowpass_q

    c = (companion or CompanionConfig()).control
    return lowpass_q(c.thrust_q_cutoff_hz if mode == "thrust" else c.position_q_cutoff_hz, dt_s)


def dob_loop_stable(p_hat: DiscreteTF, c: DiscreteTF | None, q: TfCoeffs) -> bool:
    """Whether the nominal DOB loop (P = P̂, M = Q·P̂⁻¹ from the stable inverse) is stable
    with this Q: a P̂ whose inverse had to be approximated (a zero outside the unit circle,
    e.g. an ARX fit of a fractional delay) can make it unstable, and the DOB cannot use it."""
    from companion.control.analysis import check_design
    from companion.control.dob import stable_inverse

    q_tf = DiscreteTF.from_z_inverse(list(q.num), list(q.den), p_hat.dt_s)
    inv = stable_inverse(p_hat, q_tf)
    return bool(check_design(p_hat, c, inv.m, inv.q, n_grid=64).nominal_stable)


def closed_loop_response(p_hat: DiscreteTF, c: DiscreteTF | None, r: FloatArray) -> FloatArray:
    """z of ``z = P̂{u}``, ``u = C{−z} + r`` from rest (``c=None``: ``u = r``)."""
    if c is None:
        return np.asarray(p_hat.simulate(r), dtype=float).ravel()
    p_ss, c_ss = p_hat.to_ss(), c.to_ss()
    Ap, Bp, Cp = p_ss.A, p_ss.B[:, 0], p_ss.C[0]
    Ac, Bc, Cc, Dc = c_ss.A, c_ss.B[:, 0], c_ss.C[0], float(c_ss.D[0, 0])
    xp, xc = np.zeros(Ap.shape[0]), np.zeros(Ac.shape[0])
    z = np.empty(r.size)
    for k in range(r.size):
        zk = float(Cp @ xp)
        e = -zk
        uk = float(Cc @ xc) + Dc * e + float(r[k])
        xp = Ap @ xp + Bp * uk
        xc = Ac @ xc + Bc * e
        z[k] = zk if math.isfinite(zk) else math.inf
    return z


def _mirror_stable(a: FloatArray) -> FloatArray:
    roots = np.roots(a)
    fixed = [rt if abs(rt) <= 1.0 else 1.0 / np.conj(rt) for rt in roots]
    out = np.real(np.poly(fixed)) if fixed else np.ones(1)
    return np.asarray(out, dtype=float)


def _fit_sm(
    segments: list[tuple[FloatArray, FloatArray]],
    order: tuple[int, int, int],
    prefilter_hz: float,
    iterations: int,
    dt_s: float,
) -> ArxModel:
    """Steiglitz–McBride pre-filtered ARX over one or more records (u, z): each segment is
    filtered on its own and the regressor rows of all segments are stacked."""
    bf, af = signal.butter(2, prefilter_hz * 2.0 * dt_s)
    na, nb, nk = order

    def fit(den: FloatArray) -> ArxModel:
        return fit_arx_segments(
            [(signal.lfilter(bf, den, u), signal.lfilter(bf, den, z)) for u, z in segments],
            na,
            nb,
            nk,
        )

    m = fit(np.asarray(af, dtype=float))
    for _ in range(iterations):
        m = fit(np.asarray(np.convolve(af, _mirror_stable(np.r_[1.0, m.a])), dtype=float))
    return m


def _drive(rec: ExcitationRecord) -> FloatArray:
    """What drives the validation simulation besides the model's own feedback: thrust mode
    ``u − u_a1`` (the excitation, minus the DOB's estimate when a DOB ran: everything but C's
    output), position mode the applied setpoint ``u`` (the autopilot's loop is inside P)."""
    d = rec.u - rec.u_a1 if rec.mode == "thrust" else rec.u
    return np.asarray(d - d.mean(), dtype=float)


def identify(
    records: ExcitationRecord | Sequence[ExcitationRecord],
    *,
    orders: tuple[tuple[int, int, int], ...] = DEFAULT_ORDERS,
    holdout_fraction: float = 0.3,
    prefilter_hz: float = 5.0,
    sm_iterations: int = 8,
    vaf_tolerance: float = 0.1,
    cancel_tol: float = 0.01,
    max_pole_radius: float = 1.005,
    companion: CompanionConfig | None = None,
    validate_on: Literal["z", "dz"] = "z",
) -> Identification:
    """Fit and select P̂ from one or more excitation records of one mode (module docstring).

    Each record is split: its first ``1 − holdout_fraction`` is fitted (all records' rows
    together), its tail validated; a candidate's VAF is the sample-weighted mean over the
    records' tails. Each fitted candidate is reduced by cancelling pole/zero pairs closer
    than ``cancel_tol`` (the pre-filtered fit tends to add a cancelling pair near z = 1 for
    the slow drift of the hover) and rejected if a pole lies outside ``|z| ≤ max_pole_radius``
    (a marginal integrator is physical, a clearly unstable pole is not). Only candidates whose
    nominal DOB loop is stable compete (if none is, the best is kept with a note, and the
    design checks report it); among them the parsimony rule of the module docstring picks.
    Model size for the tie-break is the reduced order. ``validate_on="dz"`` scores the VAF
    of the sample-to-sample change of z instead of z: the integrators' low-frequency drift
    then no longer dominates the score, so the fit above ~1 Hz (where Q and M act) decides.
    """
    recs = [records] if isinstance(records, ExcitationRecord) else list(records)
    if not recs:
        raise ValueError("no excitation record")
    rec = recs[0]
    for other in recs[1:]:
        if other.mode != rec.mode or abs(other.dt_s - rec.dt_s) > 1e-9:
            raise ValueError(
                f"records of different modes or sample times ({rec.mode}/{rec.dt_s:g} s, "
                f"{other.mode}/{other.dt_s:g} s) cannot be identified together"
            )
    hover = float(np.mean([r.hover_thrust for r in recs]))
    train: list[tuple[FloatArray, FloatArray]] = []
    tails: list[tuple[FloatArray, FloatArray, int]] = []  # (drive, z, split) per record
    for r in recs:
        u = r.u - r.u.mean()
        z = r.z_m - r.z_m.mean()
        split = round(u.size * (1.0 - holdout_fraction))
        train.append((u[:split], z[:split]))
        tails.append((_drive(r), z, split))
    n_tail = sum(z.size - split for _, z, split in tails)
    c = baseline_lti(rec.mode, hover, rec.dt_s, companion)
    q = design_q(rec.mode, hover, rec.dt_s, companion)
    scores: dict[tuple[int, int, int], float] = {}
    tfs: dict[tuple[int, int, int], DiscreteTF] = {}
    stable: dict[tuple[int, int, int], bool] = {}
    for order in orders:
        try:
            model = _fit_sm(train, order, prefilter_hz, sm_iterations, rec.dt_s)
            tf = model.to_tf(rec.dt_s).minreal(cancel_tol)
            if np.any(np.abs(tf.poles()) > max_pole_radius):
                _LOG.debug("order %s rejected: poles %s", order, tf.poles())
                continue
            score = 0.0
            with np.errstate(all="ignore"):
                for drive, z, split in tails:
                    sim = closed_loop_response(tf, c, drive)
                    y, y_sim = z[split:], sim[split:]
                    if validate_on == "dz":
                        y, y_sim = np.diff(y), np.diff(y_sim)
                    score += vaf(y, y_sim) * (z.size - split) / n_tail
            stable[order] = dob_loop_stable(tf, c, q)
        except (ValueError, np.linalg.LinAlgError, DesignError) as exc:
            _LOG.debug("order %s failed: %s", order, exc)
            continue
        scores[order] = score if math.isfinite(score) else -math.inf
        tfs[order] = tf
    if not scores:
        raise RuntimeError("no ARX candidate could be fitted")

    def size(o: tuple[int, int, int]) -> int:
        return int(tfs[o].den.size - 1 + np.flatnonzero(tfs[o].num).size)

    usable = {o: v for o, v in scores.items() if stable[o]}
    pool = usable or scores
    top = max(pool.values())
    tied = sorted(
        (o for o, v in pool.items() if v >= top - vaf_tolerance), key=lambda o: (size(o), o)
    )
    best = tied[0]
    skipped = sorted((o for o, v in scores.items() if not stable[o] and v > scores[best]))
    if not usable:
        _LOG.warning("no ARX candidate gives a stable nominal DOB loop")
    tf = tfs[best]
    num, den = np.asarray(tf.num, dtype=float), np.asarray(tf.den, dtype=float)
    width = max(num.size, den.size)
    num = np.r_[np.zeros(width - num.size), num]
    den = np.r_[np.zeros(width - den.size), den]
    p_hat = TfCoeffs.of(num / den[0], den / den[0])
    n_samples = sum(r.u.size for r in recs)
    notes = [
        f"excitation: {len(recs)} record(s), {n_samples} samples at {rec.dt_s:g} s, mode "
        f"{rec.mode}",
        f"Steiglitz–McBride pre-filtered ARX by RLS ({sm_iterations} iterations, "
        f"{prefilter_hz:g} Hz Butterworth pre-filter)",
        f"held-out closed-loop VAF of {'Δz' if validate_on == 'dz' else 'z'} on the last "
        f"{100 * holdout_fraction:.0f} % of each record",
        f"P̂ poles {np.round(tf.poles(), 4).tolist()}, zeros {np.round(tf.zeros(), 4).tolist()}",
        f"order: the smallest within {vaf_tolerance:g} VAF points of the best among the "
        "candidates whose nominal DOB loop (this mode's Q, stable inverse) is stable",
        *(
            f"order {o} (VAF {scores[o]:.2f} %) skipped: its nominal DOB loop is unstable "
            f"(zeros {np.round(tfs[o].zeros(), 4).tolist()})"
            for o in skipped
        ),
    ]
    if not usable:
        notes.append("no candidate gives a stable nominal DOB loop")
    _LOG.info("identified P̂ order (na, nb, nk) = %s, held-out VAF %.2f %%", best, scores[best])
    return Identification(
        p_hat=p_hat,
        order=best,
        holdout_vaf={f"{o[0]},{o[1]},{o[2]}": v for o, v in scores.items()},
        vaf_percent=scores[best],
        mode=rec.mode,
        dt_s=rec.dt_s,
        notes=notes,
        dob_loop_stable=bool(stable[best]),
    )
