"""The drop dataset: N simulated (or real) drops → MCAP logs, labels and a manifest.

Layout of a dataset directory::

    flights/drop_000_m0.0200kg.mcap   one log per drop, the daemon's schema
    labels.npz                         masses_kg (N,), labels (N, 770), offsets, fit_rms_m, dt_s
    manifest.json                      masses, seeds, plant, design (P̂), label config, hashes

Simulated flights (:func:`build_dataset`) use :func:`companion.flight.sim_drop.fly_drop`: take off,
hover at 1 m, settle, release, record 7.7 s + margin, at 100 Hz faster than real time; flight i
uses plant seed ``seed·1000 + i`` (mocap noise and release jitter differ per flight). The DOB
during dataset flights is the **standard DOB** by default (the daemon's default setting: the
vehicle stays near the hover point, so the linear model P̂ the label relies on holds best);
``none`` is available. The label does not depend on it: it is computed from the applied input
``u_a2`` and the measured altitude (:mod:`companion.predictor.labels`), whatever produced them.

Labels are always computed by reading the MCAP file back (:func:`label_log`), i.e. by the same
code as ``companion dataset --from-logs DIR`` on real flight logs. P̂ comes from the log (the
``start`` event's ``design``, or the ``/config`` snapshot's ``design``) unless given.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from companion.flightlog.trace import trace_from_log
from companion.predictor.labels import LabelConfig, compute_label
from companion.wire.mission import ActuationMode, DobSetting

__all__ = [
    "Dataset",
    "DatasetConfig",
    "build_dataset",
    "dataset_masses",
    "design_from_log",
    "label_log",
    "labels_from_logs",
    "load_dataset",
]

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DatasetConfig:
    """n: flights. mass_min_kg, mass_max_kg: evenly spread masses, kg (or ``masses_kg``).
    mode: DOB channel. dob: DOB during the flights. seed: base seed. plant_path: SITL plant TOML
    (``None``: defaults). workers: processes. capacity_kg: predictor input scale, kg."""

    n: int = 85
    mass_min_kg: float = 0.02
    mass_max_kg: float = 0.19
    masses_kg: tuple[float, ...] | None = None
    mode: ActuationMode = ActuationMode.THRUST
    dob: DobSetting = DobSetting.STANDARD
    seed: int = 0
    plant_path: Path | None = None
    workers: int = 2
    capacity_kg: float = 0.19
    label: LabelConfig = field(default_factory=LabelConfig)


@dataclass(slots=True)
class Dataset:
    """Loaded dataset: masses (N,) kg, labels (N, n_steps) DOB-channel units, manifest."""

    masses_kg: FloatArray
    labels: FloatArray
    dt_s: float
    mode: str
    capacity_kg: float
    manifest: dict[str, Any]
    labels_sha256: str = ""


def dataset_masses(cfg: DatasetConfig) -> FloatArray:
    """The flights' masses, kg."""
    if cfg.masses_kg is not None:
        return np.asarray(cfg.masses_kg, dtype=np.float64)
    return np.round(np.linspace(cfg.mass_min_kg, cfg.mass_max_kg, cfg.n), 6)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def design_from_log(config: dict[str, Any], events: list[dict[str, Any]]) -> dict[str, Any]:
    """The DOB design (``P_hat`` etc., z⁻¹ coefficients) recorded in a log."""
    for e in events:
        if e.get("kind") == "start" and isinstance(e.get("design"), dict):
            return dict(e["design"])
    if isinstance(config.get("design"), dict):
        return dict(config["design"])
    raise ValueError("log records no DOB design (no start event with 'design')")


def label_log(
    path: Path, label_cfg: LabelConfig, p_hat: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Label of one log file: ``{"mass_kg", "label", "offset", "fit_rms_m", "p_hat"}``."""
    from companion.flightlog import read_flight_log

    trace = trace_from_log(path)
    if p_hat is None:
        log = read_flight_log(path)
        design = design_from_log(log.config, [m for _, m in log.get("/event", [])])
        p_hat = design["P_hat"]
    lab = compute_label(trace, p_hat["num"], p_hat["den"], label_cfg)
    return {
        "mass_kg": trace.mass_kg,
        "label": lab.d,
        "offset": lab.offset,
        "fit_rms_m": lab.fit_rms_m,
        "p_hat": {"num": list(p_hat["num"]), "den": list(p_hat["den"])},
        "mode": trace.mode,
    }


def _fly_one(job: tuple[int, float, int, DatasetConfig, str]) -> dict[str, Any]:
    from companion.flight.sim_drop import DropFlightConfig, fly_drop
    from sitl.config import load_plant_config

    index, mass, seed, cfg, path_s = job
    path = Path(path_s)
    plant = load_plant_config(cfg.plant_path)
    fcfg = DropFlightConfig(
        mass_kg=float(mass),
        seed=seed,
        mode=cfg.mode,
        dob=cfg.dob,
        plant=plant,
        record_s=cfg.label.window_s + cfg.label.margin_s + 0.2,
    )
    flight = fly_drop(fcfg, log_path=path)
    row = label_log(path, cfg.label)
    row.update(
        index=index,
        seed=seed,
        path=path.name,
        sha256=_sha256(path),
        l2_m=flight.report.get("l2_m"),
        flight_wall_s=flight.wall_time_s,
    )
    return row


def _write_outputs(
    out_dir: Path, rows: list[dict[str, Any]], manifest: dict[str, Any], dt_s: float
) -> Dataset:
    rows = sorted(rows, key=lambda r: r["index"])
    masses = np.array([r["mass_kg"] for r in rows], dtype=np.float64)
    labels = np.stack([r["label"] for r in rows])
    npz = out_dir / "labels.npz"
    np.savez(
        npz,
        masses_kg=masses,
        labels=labels,
        offsets=np.array([r["offset"] for r in rows]),
        fit_rms_m=np.array([r["fit_rms_m"] for r in rows]),
        dt_s=np.array(dt_s),
    )
    manifest["labels_sha256"] = _sha256(npz)
    manifest["files"] = [
        {
            k: r[k]
            for k in ("path", "mass_kg", "seed", "sha256", "offset", "fit_rms_m", "l2_m")
            if k in r
        }
        for r in rows
    ]
    manifest["p_hat"] = rows[0]["p_hat"] if rows else None
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return load_dataset(out_dir)


def build_dataset(cfg: DatasetConfig, out_dir: Path, *, progress: bool = True) -> Dataset:
    """Fly the drops (in ``cfg.workers`` processes), write logs, labels and the manifest."""
    from sitl.config import load_plant_config

    out_dir = Path(out_dir)
    flights = out_dir / "flights"
    flights.mkdir(parents=True, exist_ok=True)
    masses = dataset_masses(cfg)
    jobs = [
        (i, float(m), cfg.seed * 1000 + i, cfg, str(flights / f"drop_{i:03d}_m{m:.4f}kg.mcap"))
        for i, m in enumerate(masses)
    ]
    t0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="drops", unit="drop", disable=not progress)
    if cfg.workers > 1:
        ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
        with ctx.Pool(cfg.workers) as pool:
            for row in pool.imap_unordered(_fly_one, jobs):
                rows.append(row)
                bar.update()
    else:
        for job in jobs:
            rows.append(_fly_one(job))
            bar.update()
    bar.close()
    wall = time.monotonic() - t0
    plant = load_plant_config(cfg.plant_path)
    plant_json = json.dumps(plant.model_dump(mode="json"), sort_keys=True)
    manifest: dict[str, Any] = {
        "format": 1,
        "source": "simulation (companion.flight.sim_drop, sitl.vehicle.SimVehicle px4)",
        "n": len(jobs),
        "mode": cfg.mode,
        "dob": cfg.dob,
        "seed": cfg.seed,
        "masses_kg": masses.tolist(),
        "seeds": [j[2] for j in jobs],
        "capacity_kg": cfg.capacity_kg,
        "plant": json.loads(plant_json),
        "plant_path": None if cfg.plant_path is None else str(cfg.plant_path),
        "plant_sha256": hashlib.sha256(plant_json.encode()).hexdigest(),
        "label_config": asdict(cfg.label),
        "workers": cfg.workers,
        "wall_time_s": wall,
    }
    _LOG.info("%d drops flown in %.1f s wall (%d workers)", len(jobs), wall, cfg.workers)
    return _write_outputs(out_dir, rows, manifest, cfg.label.dt_s)


def labels_from_logs(
    log_dir: Path,
    out_dir: Path,
    *,
    label_cfg: LabelConfig | None = None,
    p_hat: dict[str, Any] | None = None,
    capacity_kg: float = 0.19,
    progress: bool = True,
) -> Dataset:
    """Label every ``*.mcap`` drop log under ``log_dir`` (real or simulated flights)."""
    lcfg = label_cfg or LabelConfig()
    paths = sorted(Path(log_dir).rglob("*.mcap"))
    if not paths:
        raise ValueError(f"no .mcap logs under {log_dir}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    for i, path in enumerate(tqdm(paths, desc="logs", unit="log", disable=not progress)):
        try:
            row = label_log(path, lcfg, p_hat)
        except ValueError as exc:
            _LOG.warning("skipping %s: %s", path, exc)
            continue
        if row["mass_kg"] is None:
            _LOG.warning("skipping %s: drop_command has no mass_kg", path)
            continue
        row.update(index=i, seed=None, path=str(path), sha256=_sha256(path))
        rows.append(row)
    manifest: dict[str, Any] = {
        "format": 1,
        "source": f"flight logs under {log_dir}",
        "n": len(rows),
        "mode": rows[0]["mode"] if rows else "thrust",
        "dob": None,
        "masses_kg": [r["mass_kg"] for r in rows],
        "capacity_kg": capacity_kg,
        "label_config": asdict(lcfg),
        "wall_time_s": time.monotonic() - t0,
    }
    return _write_outputs(out_dir, rows, manifest, lcfg.dt_s)


def load_dataset(directory: Path) -> Dataset:
    """Read ``labels.npz`` and ``manifest.json`` of a dataset directory."""
    directory = Path(directory)
    manifest = json.loads((directory / "manifest.json").read_text())
    npz = directory / "labels.npz"
    with np.load(npz, allow_pickle=False) as data:
        masses = np.asarray(data["masses_kg"], dtype=np.float64)
        labels = np.asarray(data["labels"], dtype=np.float64)
        dt_s = float(data["dt_s"])
    return Dataset(
        masses_kg=masses,
        labels=labels,
        dt_s=dt_s,
        mode=str(manifest.get("mode", "thrust")),
        capacity_kg=float(manifest.get("capacity_kg", 0.19)),
        manifest=manifest,
        labels_sha256=_sha256(npz),
    )
