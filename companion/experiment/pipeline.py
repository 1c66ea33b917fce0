"""The experiment of the paper's section 4, steps 1–6, with artefact reuse and step timings.

1. identify P̂ (:mod:`companion.experiment.identify`);
2. design M, Q and the learning filters L (:func:`~companion.experiment.steps.design_step`);
3. collect the drop dataset (in-process, :func:`~companion.experiment.steps.dataset_step`);
4. train the predictor (torch, :func:`~companion.experiment.steps.train_step`);
5. precompute the learning signals (:func:`~companion.experiment.steps.signals_step`);
6. fly every case — none, standard, hybrid per method — at each mass, through the whole
   product (``full``, :mod:`companion.experiment.fullstack`), the same with PX4 SITL (SIH) as
   the vehicle (``px4``, :mod:`sitl.px4sih`; steps 1–5 still use the built-in plant) or
   in-process (``sim``, :mod:`companion.experiment.simstack`).

Steps 1–5 are stored under ``<out>/artefacts/<step>`` and reused when their inputs (and the
keys of the steps they read) are unchanged (:mod:`companion.experiment.artefacts`); step 6 is
always flown. The report (``report.json``; schema in docs/experiment-report-schema.md), the
table (``table.md``, ``table.txt``), the figures (``figures/*.png``) and the step-6 MCAP logs
(``logs/``) are written under ``<out>``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from companion.config import CompanionConfig
from companion.control.design import TfCoeffs
from companion.experiment.artefacts import ArtefactStore, StepDir, file_sha256
from companion.experiment.identify import (
    ExcitationConfig,
    fly_excitation,
    identify,
)
from companion.experiment.simstack import CaseResult, fly_cases_sim, make_cases
from companion.experiment.steps import (
    dataset_step,
    design_step,
    load_design,
    signals_step,
    train_step,
)
from companion.experiment.table import COMPARE_NOTE, markdown_table, ratios, text_table
from companion.wire.mission import ActuationMode
from sitl.config import PlantConfig, load_plant_config

__all__ = ["SCHEMA_VERSION", "ExperimentConfig", "case_seeds", "run_experiment"]

_LOG = logging.getLogger(__name__)
SCHEMA_VERSION = 1
#: MPC_THR_HOVER of PX4's SIH quadrotor X airframe (``rc.mc_defaults``), what the daemons read.
PX4_MPC_THR_HOVER = 0.5
#: Bumped when a step's code changes what it produces (part of every artefact key).
PIPELINE_VERSION = 3  # 2: the DOB runs through the hover (dataset flights); 3: DOB-usable P̂ order


@dataclass(slots=True)
class ExperimentConfig:
    """Options of ``companion experiment`` (see its ``--help``)."""

    out_dir: Path
    json_path: Path | None = None
    masses: list[float] = field(default_factory=lambda: [0.095, 0.145])
    plant_path: Path | None = None
    mode: ActuationMode = ActuationMode.THRUST
    autopilot: Literal["px4", "ardupilot"] = "px4"
    seed: int = 0
    stack: Literal["full", "sim", "px4"] = "full"
    trials: int = 0
    methods: list[str] = field(default_factory=lambda: ["paper", "weighted", "lifted"])
    default_method: str = "lifted"
    n_dataset: int = 85
    dataset_mass_range_kg: tuple[float, float] = (0.02, 0.19)
    train_iterations: int = 400
    train_decimation: int = 10
    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    workers: int = 2
    parallel_flights: int = 2
    figures: bool = True
    progress: bool = True


def case_seeds(masses: list[float], seed: int) -> dict[float, int]:
    """Plant seed per step-6 mass (all cases of a mass share it; disjoint from the dataset's
    ``seed·1000 + i``)."""
    return {m: 900_000 + seed * 100 + i for i, m in enumerate(masses)}


class _Steps:
    """Runs and times the steps, reusing artefacts."""

    def __init__(self, cfg: ExperimentConfig, log: Callable[[str], None]) -> None:
        self.cfg = cfg
        self.store = ArtefactStore(cfg.out_dir)
        self.times: list[dict[str, Any]] = []
        self.log = log

    def run(
        self, name: str, inputs: dict[str, Any], work: Callable[[StepDir], dict[str, Any]]
    ) -> StepDir:
        t0 = time.monotonic()
        step = self.store.step(name, {"pipeline_version": PIPELINE_VERSION, **inputs})
        reused = step.reusable
        self.log(
            f"[{len(self.times) + 1}] {name}: " + ("reusing artefacts" if reused else "running")
        )
        if not reused:
            step.commit(work(step))
        dt = time.monotonic() - t0
        self.times.append({"step": name, "time_s": round(dt, 3), "reused": reused})
        self.log(
            f"[{len(self.times)}] {name}: done in {dt:.1f} s" + (" (reused)" if reused else "")
        )
        return step


def run_experiment(
    cfg: ExperimentConfig, *, log: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run steps 1–6 and write every output; returns the report dict."""
    say = log or (lambda msg: _LOG.info("%s", msg))
    t_start = time.monotonic()
    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    plant = load_plant_config(cfg.plant_path)
    plant_values = plant.model_dump(mode="json")
    comp = CompanionConfig()
    control = comp.control.model_copy(update={"mode": ActuationMode(cfg.mode)})
    comp = comp.model_copy(update={"control": control})
    steps = _Steps(cfg, say)

    # 1. identification: excitation flight of the empty vehicle (no payload hooked)
    ident_plant = plant.model_copy(update={"payload_mass_kg": 0.0, "seed": cfg.seed})
    ident_plant = PlantConfig.model_validate(ident_plant.model_dump())

    def do_identify(step: StepDir) -> dict[str, Any]:
        rec = fly_excitation(ident_plant, mode=cfg.mode, companion=comp, config=cfg.excitation)
        np.savez(step.path / "excitation.npz", **rec.to_npz())
        return {
            "identification": identify(rec, companion=comp).to_json(),
            "hover_thrust": rec.hover_thrust,
        }

    s1 = steps.run(
        "identify",
        {"plant": ident_plant, "mode": cfg.mode, "excitation": asdict(cfg.excitation)},
        do_identify,
    )
    ident = s1.result["identification"]
    hover = float(s1.result["hover_thrust"])
    p_hat = TfCoeffs.of(ident["P_hat"]["num"], ident["P_hat"]["den"])

    # 2. design
    s2 = steps.run(
        "design",
        {
            "identify": s1.key,
            "methods": cfg.methods,
            "mode": cfg.mode,
            "control": comp.control,
            "limits": comp.limits,
        },
        lambda st: design_step(
            p_hat,
            mode=cfg.mode,
            hover_thrust=hover,
            methods=cfg.methods,
            companion=comp,
            out_dir=st.path,
        ),
    )
    design = load_design(s2.path / "design.json", cfg.mode)

    # 3. dataset
    lo, hi = cfg.dataset_mass_range_kg
    s3 = steps.run(
        "dataset",
        {"design": s2.key, "plant": plant, "n": cfg.n_dataset, "range": [lo, hi], "seed": cfg.seed},
        lambda st: dataset_step(
            design,
            plant,
            n=cfg.n_dataset,
            mass_min_kg=lo,
            mass_max_kg=hi,
            seed=cfg.seed,
            out_dir=st.path,
            workers=cfg.workers,
            progress=cfg.progress,
        ),
    )

    # 4. training (torch only here)
    s4 = steps.run(
        "train",
        {
            "dataset": s3.key,
            "iterations": cfg.train_iterations,
            "seed": cfg.seed,
            "decimation": cfg.train_decimation,
        },
        lambda st: train_step(
            s3.path,
            st.path,
            iterations=cfg.train_iterations,
            seed=cfg.seed,
            decimation=cfg.train_decimation,
            progress=cfg.progress,
        ),
    )
    weights = s4.path / "predictor.npz"

    # 5. learning signals, for the methods whose learning filter could be designed (a method
    # that failed is reported as failed in its cases; the others go on)
    failed: dict[str, str] = dict(s2.result.get("failed_methods", {}))
    hybrid_methods = [m for m in cfg.methods if m not in failed]
    for meth, err in failed.items():
        say(f"[2] design: learning filter {meth!r} failed ({err[:120]}); its cases are skipped")
    s5 = steps.run(
        "signals",
        {
            "design": s2.key,
            "train": s4.key,
            "masses": cfg.masses,
            "methods": hybrid_methods,
            "weights": file_sha256(weights),
        },
        lambda st: signals_step(
            design,
            hover_thrust=hover,
            companion=comp,
            weights=weights,
            filters=s2.path / "learning_filters.npz",
            masses=cfg.masses,
            methods=hybrid_methods,
            out_dir=st.path,
        ),
    )
    with np.load(s5.path / "signals.npz") as data:
        signals = {k: np.asarray(data[k], dtype=float) for k in data.files}

    # 6. flights
    cases = make_cases(cfg.masses, hybrid_methods)
    seeds = case_seeds(cfg.masses, cfg.seed)
    log_dir = out / "logs"
    if log_dir.exists():
        shutil.rmtree(log_dir)
    t6 = time.monotonic()
    say(f"[6] flights: {len(cases)} drops on the {cfg.stack} stack")
    results: list[CaseResult]
    if cfg.stack == "sim":
        results = fly_cases_sim(
            cases,
            design=design,
            signals=signals,
            plant=plant,
            seeds=seeds,
            log_dir=log_dir,
            companion=comp,
            progress=cfg.progress,
        )
    else:
        from companion.experiment.fullstack import FullStackOptions, fly_cases_full

        px4 = cfg.stack == "px4"
        results = fly_cases_full(
            cases,
            FullStackOptions(
                design_file=s2.path / "design.json",
                plant=plant,
                seeds=seeds,
                mode=cfg.mode,
                autopilot="px4" if px4 else cfg.autopilot,
                weights=weights,
                # the daemons read MPC_THR_HOVER from PX4 (its SIH airframe's 0.5), and their
                # learning-signal cache is keyed by the hover thrust they read
                hover_thrust=PX4_MPC_THR_HOVER if px4 else hover,
                work_dir=out / "fullstack",
                log_dir=log_dir,
                parallel=1 if px4 else cfg.parallel_flights,
                signals=signals,
                vehicle="px4" if px4 else "builtin",
            ),
            say=say,
        )
    dt6 = time.monotonic() - t6
    steps.times.append({"step": f"flights_{cfg.stack}", "time_s": round(dt6, 3), "reused": False})
    say(f"[6] flights: done in {dt6:.1f} s")

    case_json = [r.to_json() for r in results] + failed_cases(cfg.masses, failed)
    report: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "stack": cfg.stack,
        "default_method": cfg.default_method,
        "methods": hybrid_methods,
        "failed_methods": failed,
        "mode": cfg.mode,
        "autopilot": cfg.autopilot if cfg.stack == "full" else "px4",
        "vehicle": "px4-sih" if cfg.stack == "px4" else "builtin",
        "seed": cfg.seed,
        "masses_kg": list(cfg.masses),
        "plant_file": None if cfg.plant_path is None else str(cfg.plant_path),
        "plant": plant_values,
        "design": {**s2.result, "identification": ident},
        "dataset": s3.result,
        "predictor": s4.result,
        "signals": s5.result,
        "cases": case_json,
        "ratios": ratios(case_json, cfg.default_method),
        "checks": _checks(case_json, cfg.default_method),
        "comparison_note": COMPARE_NOTE,
        "notes": _notes(cfg),
        "steps": steps.times,
        "total_time_s": round(time.monotonic() - t_start, 3),
        "case_seeds": {f"{m:.4f}": s for m, s in seeds.items()},
    }
    report["predictor"]["heldout_relative_error"] = _heldout_error(
        results, signals, design, cfg.default_method
    )
    if cfg.trials > 0 and cfg.default_method in failed:
        report["montecarlo"] = {"skipped": f"the default method {cfg.default_method!r} failed"}
    elif cfg.trials > 0:
        from companion.experiment.montecarlo import run_trials

        t7 = time.monotonic()
        report["montecarlo"] = run_trials(
            cfg.trials,
            design=design,
            signals=signals,
            plant=plant,
            masses=cfg.masses,
            method=cfg.default_method,
            seed=cfg.seed,
            companion=comp,
            progress=cfg.progress,
        )
        steps.times.append(
            {"step": "montecarlo", "time_s": round(time.monotonic() - t7, 3), "reused": False}
        )
    if cfg.figures:
        from companion.experiment.figures import write_figures

        t8 = time.monotonic()
        report["figures"] = write_figures(
            out / "figures",
            report=report,
            results=results,
            signals=signals,
            design_dir=s2.path,
            train_dir=s4.path,
            design=design,
            hover=hover,
            companion=comp,
        )
        steps.times.append(
            {"step": "figures", "time_s": round(time.monotonic() - t8, 3), "reused": False}
        )
    report["total_time_s"] = round(time.monotonic() - t_start, 3)
    _write_outputs(report, out, cfg.json_path)
    return report


def failed_cases(masses: list[float], failed: dict[str, str]) -> list[dict[str, Any]]:
    """The report's ``cases`` entries of the hybrid cases whose method failed in the design
    step: no flight, ``failed`` true and the method's error."""
    return [
        {
            "mass_kg": m,
            "dob": "hybrid",
            "method": meth,
            "failed": True,
            "error": err,
            "l2_m": None,
            "max_dev_m": None,
            "ss_err_m": None,
            "log": None,
        }
        for m in masses
        for meth, err in failed.items()
    ]


def _notes(cfg: ExperimentConfig) -> list[str]:
    dob = (
        "the DOB of each case runs from offboard entry through the hover and the drop (the "
        "hybrid DOB hovers as the standard one and, at the release command, keeps its state "
        "and starts d_l)"
    )
    if cfg.stack == "px4":
        return [
            f"px4 stack: PX4 v1.16 SITL with SIH as the vehicle (sitl.px4sih), one PX4 per case "
            f"with SIH_MASS = 1.0 kg + payload, lowered at the daemon's release command; steps "
            f"1-5 (identification, design, dataset, training) ran on the built-in plant, so "
            f"the design is not fitted to SIH; {dob}"
        ]
    if cfg.stack == "full":
        return [
            f"full stack: {dob}; the daemons' learning-signal provider uses step 4's predictor "
            "(config predictor.weights) and this run's design file"
        ]
    return [f"sim stack: {dob}; step 4's predictor"]


def _checks(cases: list[dict[str, Any]], default_method: str) -> dict[str, Any]:
    """The issue's must-show conditions, evaluated per mass."""
    out: dict[str, Any] = {}
    for m in sorted({c["mass_kg"] for c in cases}):
        get = {(c["dob"], c["method"]): c for c in cases if c["mass_kg"] == m}
        none, std = get.get(("none", None)), get.get(("standard", None))
        hyb = get.get(("hybrid", default_method))
        if not (none and std and hyb) or hyb.get("failed"):
            continue
        out[f"{m:.3f}"] = {
            "hybrid_lt_standard_lt_none_l2": hyb["l2_m"] < std["l2_m"] < none["l2_m"],
            "hybrid_lt_standard_lt_none_max_dev": hyb["max_dev_m"]
            < std["max_dev_m"]
            < none["max_dev_m"],
            "hybrid_over_standard_l2_le_0_5": hyb["l2_m"] / std["l2_m"] <= 0.5,
            "hybrid_over_standard_l2_le_0_25": hyb["l2_m"] / std["l2_m"] <= 0.25,
        }
    return out


def _heldout_error(
    results: list[CaseResult], signals: dict[str, Any], design: Any, method: str
) -> dict[str, float]:
    """‖d_p − label‖₂/‖label‖₂ with the label computed from each standard-DOB flight of
    step 6 (masses never flown in the dataset, other seeds): the predictor's held-out error."""
    from companion.flightlog.trace import DropTrace
    from companion.predictor.labels import LabelConfig, compute_label

    out: dict[str, float] = {}
    for r in results:
        if r.case.dob != "standard" or "t_s" not in r.trace:  # refused: no flight trace
            continue
        tr = r.trace
        key = f"{method}_{r.case.mass_kg:.4f}_d_p"
        if key not in signals:
            continue
        cfg = LabelConfig(margin_s=0.0, window_s=min(7.7, float(tr["t_s"][-1]) - 0.01))
        try:
            lab = compute_label(
                DropTrace(
                    t_s=tr["t_s"], z_m=tr["z_m"], u_a2=tr["u_a2"], t_drop_s=0.0, mode=design.mode
                ),
                list(design.p_hat.num),
                list(design.p_hat.den),
                cfg,
            )
        except ValueError as exc:
            _LOG.warning("held-out label for %.3f kg failed: %s", r.case.mass_kg, exc)
            continue
        d_p = signals[key][: lab.d.size]
        out[f"{r.case.mass_kg:.4f}"] = float(np.linalg.norm(d_p - lab.d) / np.linalg.norm(lab.d))
    return out


def _write_outputs(report: dict[str, Any], out: Path, json_path: Path | None) -> None:
    text = json.dumps(report, indent=1, allow_nan=True) + "\n"
    (out / "report.json").write_text(text)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(text)
    (out / "table.md").write_text(markdown_table(report))
    (out / "table.txt").write_text(text_table(report))
