"""Steps 2–5 of the experiment: design, drop dataset, predictor training, learning signals.

Each function does one step's work into a directory and returns a JSON-ready summary; the
pipeline (:mod:`companion.experiment.pipeline`) wraps them in artefact reuse and timing.

- :func:`design_step`: Q is the daemon's Q of the mode (thrust: ``1/(τ_q s + 1)³`` at
  ``control.thrust_q_cutoff_hz``; position: the paper's ``0.4425/(z − 0.3679)``), M the stable
  causal ``Q·P̂⁻¹`` (:func:`~companion.control.dob.stable_inverse`, which may lengthen Q by a
  delay — the returned Q is used everywhere), C the daemon's baseline in LTI form. The same M
  and Q fly the standard and the hybrid DOB. Writes ``design.json`` in the daemon's design
  file format (``control.design_file``), plus the section-2.3 checks and every learning
  filter (``learning_filters.npz``: state-space matrices of the LTI ones).
- :func:`dataset_step`: ``n`` drops in-process with the identified design and the standard
  DOB, one MCAP log each, then labelled by :func:`companion.predictor.dataset.labels_from_logs`
  from the logs alone (P̂ read from each log).
- :func:`train_step`: :func:`companion.predictor.train.train_predictor` (imports torch).
- :func:`signals_step`: :func:`companion.predictor.signals.compute_learning_signal` per mass
  and method (torch-free).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from companion.config import CompanionConfig
from companion.control.analysis import DesignChecks, check_design
from companion.control.design import (
    DobDesign,
    TfCoeffs,
)
from companion.control.dob import stable_inverse
from companion.control.learning import LearningDesign
from companion.control.lti import DiscreteSS, DiscreteTF
from companion.errors import DesignError
from companion.experiment.artefacts import file_sha256
from companion.experiment.identify import baseline_lti, design_q
from companion.wire.mission import ActuationMode, DobSetting
from sitl.config import PlantConfig

__all__ = [
    "dataset_step",
    "design_step",
    "dob_design",
    "load_design",
    "signal_design",
    "signals_step",
    "tf_coeffs",
    "train_step",
]

_LOG = logging.getLogger(__name__)
_BLAS_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
FloatArray = npt.NDArray[np.float64]


def tf_coeffs(tf: DiscreteTF) -> TfCoeffs:
    """A :class:`DiscreteTF` (powers of z) as z⁻¹ coefficient lists."""
    num, den = np.asarray(tf.num, dtype=float), np.asarray(tf.den, dtype=float)
    width = max(num.size, den.size)
    num = np.r_[np.zeros(width - num.size), num]
    den = np.r_[np.zeros(width - den.size), den]
    return TfCoeffs.of(num / den[0], den / den[0])


def _tf(c: TfCoeffs, dt_s: float) -> DiscreteTF:
    return DiscreteTF.from_z_inverse(list(c.num), list(c.den), dt_s)


def _json_safe(value: Any) -> Any:
    """Replace complex numbers and numpy scalars so ``json.dumps`` accepts the value."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, complex | np.complexfloating):
        return [float(value.real), float(value.imag)]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    return value


def dob_design(
    p_hat: TfCoeffs,
    *,
    mode: ActuationMode,
    hover_thrust: float,
    companion: CompanionConfig,
    source: str,
) -> tuple[DobDesign, DesignChecks, DiscreteTF | None]:
    """Q and M for ``p_hat`` and the section-2.3 checks: Q the daemon's Q of the mode, M the
    stable causal ``Q·P̂⁻¹`` (which may lengthen Q by a delay — the returned design's Q is the
    one to fly), C the daemon's baseline in LTI form (``None`` in position mode). The design's
    notes are what the stable inverse did."""
    dt = companion.control.sample_time_s
    q_c = design_q(mode, hover_thrust, dt, companion)
    p_tf = _tf(p_hat, dt)
    inv = stable_inverse(p_tf, _tf(q_c, dt))
    design = DobDesign(
        mode, dt, p_hat, tf_coeffs(inv.q), tf_coeffs(inv.m), source, tuple(inv.actions)
    )
    c = baseline_lti(mode, hover_thrust, dt, companion)
    checks = check_design(p_tf, c, inv.m, inv.q, inverse_actions=inv.actions)
    return design, checks, c


def design_step(
    p_hat: TfCoeffs,
    *,
    mode: ActuationMode,
    hover_thrust: float,
    methods: list[str],
    companion: CompanionConfig,
    out_dir: Path,
) -> dict[str, Any]:
    """Step 2 (module docstring). Returns the ``design`` summary of the report."""
    dt = companion.control.sample_time_s
    design, checks, c = dob_design(
        p_hat, mode=mode, hover_thrust=hover_thrust, companion=companion, source="experiment"
    )
    inv_actions = list(design.notes)
    out_dir.mkdir(parents=True, exist_ok=True)
    design_file = {
        "sample_time_s": dt,
        mode: {"P_hat": p_hat.to_json(), "Q": design.q.to_json(), "M": design.m.to_json()},
    }
    (out_dir / "design.json").write_text(json.dumps(design_file, indent=1) + "\n")
    filters: dict[str, FloatArray] = {}
    learning: dict[str, Any] = {}
    failed: dict[str, str] = {}
    for method in methods:
        sd = signal_design(design, hover_thrust=hover_thrust, companion=companion, method=method)
        try:
            ld: LearningDesign = sd.learning
        except DesignError as exc:
            # One method that has no solution for this plant (e.g. the H∞ controller
            # reconstruction) is reported failed; the other methods go on.
            _LOG.warning("learning filter %s failed: %s", method, exc)
            failed[method] = str(exc)
            learning[method] = {"method": method, "failed": True, "error": str(exc)}
            continue
        learning[method] = _json_safe(ld.report())
        if ld.filter is not None:
            for name, mat in (
                ("A", ld.filter.A),
                ("B", ld.filter.B),
                ("C", ld.filter.C),
                ("D", ld.filter.D),
            ):
                filters[f"{method}_{name}"] = np.asarray(mat, dtype=float)
    np.savez(out_dir / "learning_filters.npz", **filters)  # type: ignore[arg-type]  # **kw may fill allow_pickle
    summary: dict[str, Any] = {
        "mode": mode,
        "sample_time_s": dt,
        "hover_thrust": hover_thrust,
        "P_hat": p_hat.to_json(),
        "M": design.m.to_json(),
        "Q": design.q.to_json(),
        "C": None if c is None else tf_coeffs(c).to_json(),
        "C_description": "daemon PX4-style altitude controller, exact LTI form (e → thrust "
        "deviation)"
        if c is not None
        else "none (autopilot loop inside P, C = 0)",
        "inverse_actions": inv_actions,
        "checks": _json_safe(checks.to_dict()),
        "learning_filters": learning,
        "failed_methods": failed,
        "design_file": "design.json",
        "same_M_Q_for_standard_and_hybrid": True,
    }
    (out_dir / "design_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def load_design(path: Path, mode: ActuationMode) -> DobDesign:
    """The design written by :func:`design_step`."""
    from companion.control.design import load_design_file

    d = load_design_file(path, mode)
    if d is None:
        raise ValueError(f"{path} has no {mode} design")
    return d


def signal_design(
    design: DobDesign,
    *,
    hover_thrust: float,
    companion: CompanionConfig,
    method: str,
    stored: Path | None = None,
) -> Any:
    """:class:`~companion.predictor.signals.SignalDesign` of ``design`` for ``method``; with
    ``stored`` (a ``learning_filters.npz``) an LTI filter is rebuilt instead of re-solved."""
    from companion.control.learning import design_learning_filter
    from companion.predictor.signals import SignalDesign

    lim = companion.limits
    sd = SignalDesign.for_daemon(
        design,
        hover_thrust=hover_thrust,
        thrust_min=lim.thrust_min,
        thrust_max=lim.thrust_max,
        method=method,
    )
    if stored is not None and method != "lifted":
        with np.load(stored) as data:
            if f"{method}_A" in data:
                flt = DiscreteSS(
                    data[f"{method}_A"],
                    data[f"{method}_B"],
                    data[f"{method}_C"],
                    data[f"{method}_D"],
                    design.dt_s,
                )
                sd._learning = LearningDesign(
                    method=method,  # type: ignore[arg-type]  # str: a name the npz file holds
                    dt_s=design.dt_s,
                    gamma=float("nan"),
                    hinf_norm_T=None,
                    hinf_norm_1_plus_GL=None,
                    filter=flt,
                )
    elif method == "lifted":
        sd._learning = design_learning_filter(
            "lifted", sd.F, dt_s=design.dt_s, horizon=sd.n_steps, norms=True
        )
    return sd


def _fly_dataset_drop(
    job: tuple[int, float, int, str, DobDesign, PlantConfig, str],
) -> dict[str, Any]:
    from companion.flight.sim_drop import DropFlightConfig, fly_drop
    from companion.predictor.dataset import label_log
    from companion.predictor.labels import LabelConfig

    i, mass, seed, mode, design, plant, path = job
    cfg = DropFlightConfig(
        mass_kg=mass,
        seed=seed,
        mode=ActuationMode(mode),
        dob=DobSetting.STANDARD,
        plant=plant,
        design=design,
        record_s=8.2,
    )
    flight = fly_drop(cfg, log_path=Path(path))
    row = label_log(Path(path), LabelConfig())  # P̂ read back from the log's design
    row.update(
        index=i,
        seed=seed,
        path=Path(path).name,
        sha256=file_sha256(Path(path)),
        l2_m=flight.report.get("l2_m"),
    )
    return row


def dataset_step(
    design: DobDesign,
    plant: PlantConfig,
    *,
    n: int,
    mass_min_kg: float,
    mass_max_kg: float,
    seed: int,
    out_dir: Path,
    workers: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """Step 3 (module docstring): flights and labels in ``workers`` processes, written in the
    layout of :mod:`companion.predictor.dataset` (``flights/``, ``labels.npz``,
    ``manifest.json``; read by :func:`~companion.predictor.dataset.load_dataset`)."""
    from companion.predictor.dataset import load_dataset
    from companion.predictor.labels import LabelConfig

    flights = out_dir / "flights"
    flights.mkdir(parents=True, exist_ok=True)
    masses = np.round(np.linspace(mass_min_kg, mass_max_kg, n), 6)
    jobs = [
        (
            i,
            float(m),
            seed * 1000 + i,
            design.mode,
            design,
            plant,
            str(flights / f"drop_{i:03d}_m{m:.4f}kg.mcap"),
        )
        for i, m in enumerate(masses)
    ]
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="dataset drops", unit="drop", disable=not progress)
    if workers > 1:
        # Fresh (spawned) workers with single-threaded BLAS: the label solves are dense
        # linear algebra, and `workers` processes × multi-threaded BLAS oversubscribe the
        # cores (measured: 2.5× slower with two workers on two cores).
        saved = {k: os.environ.get(k) for k in _BLAS_ENV}
        os.environ.update(dict.fromkeys(_BLAS_ENV, "1"))
        try:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(workers) as pool:
                for row in pool.imap_unordered(_fly_dataset_drop, jobs):
                    rows.append(row)
                    bar.update()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    else:
        for job in jobs:
            rows.append(_fly_dataset_drop(job))
            bar.update()
    bar.close()
    rows.sort(key=lambda r: int(r["index"]))
    lcfg = LabelConfig()
    np.savez(
        out_dir / "labels.npz",
        masses_kg=np.array([r["mass_kg"] for r in rows]),
        labels=np.stack([r["label"] for r in rows]),
        offsets=np.array([r["offset"] for r in rows]),
        fit_rms_m=np.array([r["fit_rms_m"] for r in rows]),
        dt_s=np.array(lcfg.dt_s),
    )
    manifest = {
        "format": 1,
        "source": "companion experiment (companion.flight.sim_drop, identified design)",
        "n": len(rows),
        "mode": design.mode,
        "dob": "standard",
        "seed": seed,
        "masses_kg": masses.tolist(),
        "seeds": [j[2] for j in jobs],
        "capacity_kg": plant.payload_capacity_kg,
        "plant": plant.model_dump(mode="json"),
        "label_config": asdict(lcfg),
        "p_hat": rows[0]["p_hat"] if rows else None,
        "labels_sha256": file_sha256(out_dir / "labels.npz"),
        "files": [
            {k: r[k] for k in ("path", "mass_kg", "seed", "sha256", "offset", "fit_rms_m", "l2_m")}
            for r in rows
        ],
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    ds = load_dataset(out_dir)
    fit = np.asarray([r["fit_rms_m"] for r in rows])
    return {
        "n": int(ds.masses_kg.size),
        "mass_range_kg": [float(ds.masses_kg.min()), float(ds.masses_kg.max())],
        "dob": "standard",
        "seeds": [j[2] for j in jobs],
        "label_rms": float(np.sqrt(np.mean(ds.labels**2))),
        "label_fit_rms_m_max": float(np.max(fit)) if fit.size else None,
        "labels_sha256": ds.labels_sha256,
    }


def train_step(
    dataset_dir: Path,
    out_dir: Path,
    *,
    iterations: int,
    seed: int,
    decimation: int,
    progress: bool = True,
) -> dict[str, Any]:
    """Step 4: train the predictor (torch imported here only)."""
    from companion.predictor.dataset import load_dataset
    from companion.predictor.train import TrainConfig, train_predictor, write_outputs

    ds = load_dataset(dataset_dir)
    cfg = TrainConfig(iterations=iterations, seed=seed, decimation=decimation)
    res = train_predictor(
        ds.masses_kg,
        ds.labels,
        dt_s=ds.dt_s,
        capacity_kg=ds.capacity_kg,
        mode=ds.mode,
        config=cfg,
        progress=progress,
    )
    write_outputs(res, out_dir, extra_report={"dataset_sha256": ds.labels_sha256})
    rep = res.report
    return {
        k: rep[k]
        for k in (
            "final_train_rmse",
            "final_val_rmse",
            "min_val_rmse",
            "label_rms",
            "n_samples",
            "wall_time_s",
            "weights_sha256",
        )
    }


def signals_step(
    design: DobDesign,
    *,
    hover_thrust: float,
    companion: CompanionConfig,
    weights: Path,
    filters: Path,
    masses: list[float],
    methods: list[str],
    out_dir: Path,
) -> dict[str, Any]:
    """Step 5: ``signals.npz`` with ``<method>_<mass>_{d_l,e_p,e_a_pred,d_p,d_hat_p}``."""
    from companion.control.augment import simulate_simulated_system
    from companion.predictor.inference import Predictor
    from companion.predictor.signals import compute_learning_signal

    pred = Predictor.load(weights)
    arrays: dict[str, FloatArray] = {}
    summary: dict[str, Any] = {}
    for method in methods:
        sd = signal_design(
            design, hover_thrust=hover_thrust, companion=companion, method=method, stored=filters
        )
        for m in masses:
            sig = compute_learning_signal(sd, pred, m)
            sim = simulate_simulated_system(sd.p_hat, sd.c, sd.m, sd.q, sig.d_p)
            tag = f"{method}_{m:.4f}"
            arrays.update(
                {
                    f"{tag}_d_l": sig.d_l,
                    f"{tag}_e_p": sig.e_p,
                    f"{tag}_e_a_pred": sig.e_a_pred,
                    f"{tag}_d_p": sig.d_p,
                    f"{tag}_d_hat_p": np.asarray(sim["d_hat_p"], dtype=float),
                }
            )
            summary[tag] = {
                "e_p_l2_m": float(np.linalg.norm(sig.e_p)),
                "e_a_pred_l2_m": float(np.linalg.norm(sig.e_a_pred)),
                "d_l_peak": float(np.max(np.abs(sig.d_l))),
            }
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / "signals.npz", **arrays)  # type: ignore[arg-type]  # **kw may fill allow_pickle
    return summary
