"""``companion learn``: a hybrid-DOB fit for *this* vehicle from its logged drops.

Input: MCAP logs of drops flown through the daemon (or the in-process flights) with any DOB
setting, and a DOB design file (``control.design_file`` format; from identification). Output,
all in one directory::

    design.json        the design file, byte for byte (the daemon flies exactly this)
    predictor.npz      the predictor: a release model (few drops) or the LSTM (many drops)
    signals/           the learning-signal cache for a mass grid (SignalCache layout)
    labels.npz         the drops' labels through this design's P̂
    learn_report.json  labels, predictor choice, leave-one-out errors, signal figures
    manifest.json      what binds them (companion.predictor.manifest)
    companion.toml     the config fragment naming them (``companion run --config base.toml
                       --config DIR/companion.toml``)

Labels are computed from each log's ``/dob`` ``z_m`` and ``u_a2`` (the input actually applied)
through the design file's P̂ (:func:`~companion.predictor.labels.compute_label`), so they do not
depend on the DOB that flew nor on the model stored in the log. A log sampled off the design's
Ts (a loaded machine: frames lost at the source) is resampled onto the Ts grid first
(:func:`resample_trace`: the applied input held between samples, as the vehicle saw it; the
altitude interpolated linearly), so the label is on the design's time base; a log more than
``max_rate_error`` (25 %) off is refused.

Predictor (``predictor="auto"``): the release model of
:mod:`companion.predictor.release_model` always; the LSTM (needs torch) is trained too when
there are at least ``lstm_min_drops`` drops, and replaces the release model when its
validation error is lower than the release model's leave-one-out error.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.config import CompanionConfig
from companion.control.design import DobDesign, load_design_file
from companion.flightlog.trace import DropTrace, trace_from_log
from companion.predictor.cache import SignalCache
from companion.predictor.inference import MassPredictor, Predictor
from companion.predictor.labels import LabelConfig, compute_label
from companion.predictor.manifest import MANIFEST_FORMAT, dob_design_hash
from companion.predictor.release_model import fit_release_model
from companion.predictor.signals import LearningSignalProvider, SignalDesign
from companion.wire.mission import ActuationMode

__all__ = ["LearnError", "LearnOptions", "learn", "read_drop_log", "resample_trace"]

#: A log within this fraction of the design's rate is labelled as it is.
_RESAMPLE_ABOVE = 0.005

_LOG = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


class LearnError(ValueError):
    """The logs or the design cannot make a fit (the message says which and why)."""


@dataclass(frozen=True, slots=True)
class LearnOptions:
    """method: learning-filter method of the cached signals. predictor: ``auto``,
    ``release`` or ``lstm``. lstm_min_drops: drops before ``auto`` trains the LSTM.
    masses_kg: the signal grid (``None``: the predictor's range every 5 g). mass_range_kg: the
    masses the release model serves (``None``: half the lightest to 1.25 × the heaviest drop,
    capped at the capacity). hover_thrust: thrust-mode C (``None``: the design file's, else
    the logs'). max_rate_error: allowed fraction between the logs' and the design's rate.
    predictor_scale: the release model's predictions times this (1: as fitted; for
    experiments with a deliberately wrong predictor, e.g. refinement from 0.7)."""

    method: str = "lifted"
    predictor: str = "auto"
    lstm_min_drops: int = 20
    masses_kg: tuple[float, ...] | None = None
    mass_range_kg: tuple[float, float] | None = None
    hover_thrust: float | None = None
    max_rate_error: float = 0.25
    resolution_kg: float = 0.001
    predictor_scale: float = 1.0


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_drop_log(path: Path) -> dict[str, Any]:
    """The parts of a drop log that learning needs: trace, mass, DOB, hover thrust, l2."""
    from companion.flightlog import read_flight_log

    trace = trace_from_log(path)
    log = read_flight_log(Path(path))
    events = [m for _, m in log.get("/event", [])]
    drop = next(e for e in events if e.get("kind") == "drop_command")
    start = next((e for e in events if e.get("kind") == "start"), {})
    reports = [m for _, m in log.get("/drop_report", [])]
    if trace.mass_kg is None:
        raise LearnError(f"{path}: the drop_command event has no mass_kg")
    return {
        "trace": trace,
        "mass_kg": float(trace.mass_kg),
        "dob": drop.get("dob"),
        "hover_thrust": start.get("hover_thrust"),
        "l2_m": reports[0].get("l2_m") if reports else None,
    }


def resample_trace(trace: DropTrace, dt_s: float) -> DropTrace:
    """``trace`` on the grid ``t_0 + k·dt_s``: ``u_a2`` zero-order held (the setpoint the
    vehicle flew until the next one), ``z_m`` linearly interpolated; the drop command's time
    is kept (the label's k = 0 is then the first grid sample at or after it)."""
    t = np.asarray(trace.t_s, dtype=np.float64)
    grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1) * dt_s
    held = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, t.size - 1)
    return DropTrace(
        t_s=grid,
        z_m=np.interp(grid, t, np.asarray(trace.z_m, dtype=np.float64)),
        u_a2=np.asarray(trace.u_a2, dtype=np.float64)[held],
        t_drop_s=trace.t_drop_s,
        mode=trace.mode,
        mass_kg=trace.mass_kg,
        meta={**trace.meta, "resampled_from_hz": (t.size - 1) / float(t[-1] - t[0])},
    )


def _design_hover_thrust(path: Path) -> float | None:
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    value = data.get("hover_thrust") if isinstance(data, dict) else None
    return float(value) if isinstance(value, int | float) else None


def _check_design_file_mode(path: Path, mode: str) -> None:
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    declared = data.get("mode") if isinstance(data, dict) else None
    if declared is not None and declared != mode:
        raise LearnError(f"design file {path} was made for {declared} mode, the logs fly {mode}")


def _train_lstm(
    masses: FloatArray, labels: FloatArray, *, dt_s: float, capacity_kg: float, mode: str
) -> tuple[Any, dict[str, Any]] | None:
    try:
        from companion.predictor.train import TrainConfig, train_predictor
    except ImportError as exc:
        _LOG.info("LSTM not trained: %s", exc)
        return None
    res = train_predictor(
        masses,
        labels,
        dt_s=dt_s,
        capacity_kg=capacity_kg,
        mode=mode,
        config=TrainConfig(decimation=10, threads=1),
        progress=False,
    )
    pred = Predictor(res.weights)
    val = [
        float(
            np.linalg.norm(pred.predict(float(masses[i])) - labels[i]) / np.linalg.norm(labels[i])
        )
        for i in res.val_idx
    ]
    return res, {
        "kind": "lstm",
        "val_masses_kg": [float(masses[i]) for i in res.val_idx],
        "val_rel_err": val,
        "mean_val_rel_err": float(np.mean(val)) if val else float("inf"),
        "mass_range_kg": list(pred.mass_range_kg),
    }


def _config_fragment(mode: str, method: str) -> str:
    return (
        "# Written by `companion learn`: the fit in this directory. Use it on top of the base\n"
        "# config: companion run --config base.toml --config THIS_DIR/companion.toml\n"
        "[control]\n"
        f'mode = "{mode}"\n'
        'design_file = "design.json"\n'
        f'method = "{method}"\n'
        "\n[predictor]\n"
        'manifest = "manifest.json"\n'
        'weights = "predictor.npz"\n'
        'cache_dir = "signals"\n'
    )


def learn(
    logs: list[Path],
    design_file: Path,
    out_dir: Path,
    *,
    options: LearnOptions | None = None,
    config: CompanionConfig | None = None,
) -> dict[str, Any]:
    """Labels → predictor → signals → manifest (module docstring); returns the report."""
    opts = options or LearnOptions()
    cfg = config or CompanionConfig()
    t0 = time.monotonic()
    if not logs:
        raise LearnError("no drop logs given")
    drops = []
    for path in logs:
        try:
            drops.append({"path": Path(path), **read_drop_log(Path(path))})
        except (ValueError, StopIteration, OSError) as exc:
            raise LearnError(f"{path}: not a usable drop log ({exc})") from exc
    modes = {d["trace"].mode for d in drops}
    if len(modes) != 1:
        raise LearnError(f"the logs mix actuation modes {sorted(modes)}; learn one mode at a time")
    mode = ActuationMode(modes.pop())
    _check_design_file_mode(design_file, mode)
    design: DobDesign | None = load_design_file(design_file, mode)
    if design is None:
        raise LearnError(f"design file {design_file} has no {mode} design")
    rate_hz = 1.0 / design.dt_s
    for d in drops:
        t = d["trace"].t_s
        # frames per second over the log (the median gap would hide lost frames)
        log_rate = (t.size - 1) / float(t[-1] - t[0])
        if abs(log_rate - rate_hz) > opts.max_rate_error * rate_hz:
            raise LearnError(
                f"{d['path']}: logged at {log_rate:.1f} Hz, the design's sample time is "
                f"{design.dt_s:g} s ({rate_hz:.0f} Hz): too far off to resample"
            )
        d["rate_hz"] = log_rate
        d["resampled"] = abs(log_rate - rate_hz) > _RESAMPLE_ABOVE * rate_hz
        if d["resampled"]:
            _LOG.warning("%s: logged at %.1f Hz; resampled to %.0f Hz", d["path"], log_rate,
                         rate_hz)  # fmt: skip
            d["trace"] = resample_trace(d["trace"], design.dt_s)
    hover = opts.hover_thrust or _design_hover_thrust(design_file)
    if hover is None:
        logged = [float(d["hover_thrust"]) for d in drops if d["hover_thrust"] is not None]
        hover = float(np.median(logged)) if logged else cfg.vehicle.fallback_hover_thrust
    # labels through this design's P̂
    lcfg = LabelConfig(window_s=cfg.payload.window_s, dt_s=design.dt_s)
    rows = []
    for d in drops:
        try:
            lab = compute_label(d["trace"], list(design.p_hat.num), list(design.p_hat.den), lcfg)
        except ValueError as exc:
            raise LearnError(f"{d['path']}: {exc}") from exc
        rows.append((d, lab))
    masses = np.array([d["mass_kg"] for d, _ in rows])
    labels = np.stack([lab.d for _, lab in rows])
    cap = cfg.payload.capacity_kg
    lo_hi = opts.mass_range_kg or (0.5 * float(masses.min()), min(cap, 1.25 * float(masses.max())))
    release, release_report = fit_release_model(
        masses, labels, dt_s=design.dt_s, mode=mode, mass_range_kg=lo_hi
    )
    if opts.predictor_scale != 1.0:
        if opts.predictor == "lstm":
            raise LearnError("predictor_scale applies to the release model only")
        release = release.scaled(opts.predictor_scale)
        release_report["scale"] = opts.predictor_scale
    chosen: MassPredictor = release
    predictor_report: dict[str, Any] = {"release_model": release_report, "chosen": "release-model"}
    lstm_result = None
    want_lstm = opts.predictor == "lstm" or (
        opts.predictor == "auto"
        and masses.size >= opts.lstm_min_drops
        and opts.predictor_scale == 1.0
    )
    if want_lstm:
        trained = _train_lstm(masses, labels, dt_s=design.dt_s, capacity_kg=cap, mode=mode)
        if trained is None and opts.predictor == "lstm":
            raise LearnError("--predictor lstm needs torch (pip install companion[train])")
        if trained is not None:
            lstm_result, lstm_report = trained
            predictor_report["lstm"] = lstm_report
            loo = release_report["orders"][str(release_report["order"])]["mean_rel_err"]
            if opts.predictor == "lstm" or lstm_report["mean_val_rel_err"] < loo:
                chosen = Predictor(lstm_result.weights)
                predictor_report["chosen"] = "lstm"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(design_file, out / "design.json")
    weights_path = out / "predictor.npz"
    if isinstance(chosen, Predictor):
        from companion.predictor.weights_io import save_weights

        save_weights(chosen.weights, weights_path)
    else:
        release.save(weights_path)
    np.savez(
        out / "labels.npz",
        masses_kg=masses,
        labels=labels,
        offsets=np.array([lab.offset for _, lab in rows]),
        fit_rms_m=np.array([lab.fit_rms_m for _, lab in rows]),
        dt_s=np.array(design.dt_s),
    )
    # the learning signals for the mass grid, in the cache the daemon reads
    sdesign = SignalDesign.for_daemon(
        design,
        hover_thrust=hover,
        thrust_min=cfg.limits.thrust_min,
        thrust_max=cfg.limits.thrust_max,
        method=opts.method,
        n_steps=lcfg.n_steps,
    )
    cache = SignalCache(out / "signals", mass_resolution_kg=opts.resolution_kg)
    provider = LearningSignalProvider(sdesign, chosen, cache)
    lo, hi = chosen.mass_range_kg
    grid = (
        [m for m in opts.masses_kg if lo - 1e-9 <= m <= hi + 1e-9]
        if opts.masses_kg is not None
        else [round(float(m), 6) for m in np.arange(np.ceil(lo / 0.005) * 0.005, hi + 1e-9, 0.005)]
    )
    t_sig = time.monotonic()
    signal_rows = []
    for m in grid:
        sig = provider.get(m)
        signal_rows.append(
            {
                "mass_kg": sig.mass_kg,
                "d_l_max_abs": float(np.max(np.abs(sig.d_l))),
                "e_p_l2_m": float(np.linalg.norm(sig.e_p)),
                "e_a_pred_l2_m": float(np.linalg.norm(sig.e_a_pred)),
            }
        )
    signals_wall = time.monotonic() - t_sig
    manifest: dict[str, Any] = {
        "format": MANIFEST_FORMAT,
        "kind": "companion-learn",
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "mode": str(mode),
        "sample_time_s": design.dt_s,
        "n_steps": lcfg.n_steps,
        "window_s": lcfg.window_s,
        "design": {
            "file": "design.json",
            "source": str(design_file),
            "sha256": _sha256(out / "design.json"),
            "hash": dob_design_hash(design),
            "hover_thrust": hover,
        },
        "predictor": {
            "kind": predictor_report["chosen"],
            "file": "predictor.npz",
            "weights_sha256": chosen.weights_hash,
            "mass_range_kg": [lo, hi],
        },
        "signals": {
            "dir": "signals",
            "namespace": provider.namespace,
            "method": opts.method,
            "key": provider.key,
            "resolution_kg": opts.resolution_kg,
            "masses_kg": [r["mass_kg"] for r in signal_rows],
        },
        "drops": [
            {
                "log": str(d["path"]),
                "sha256": _sha256(d["path"]),
                "mass_kg": d["mass_kg"],
                "dob": d["dob"],
                "rate_hz": d["rate_hz"],
                "resampled": d["resampled"],
                "l2_m": d["l2_m"],
                "label_fit_rms_m": lab.fit_rms_m,
            }
            for d, lab in rows
        ],
        "labels": "labels.npz",
        "report": "learn_report.json",
    }
    report = {
        "mode": str(mode),
        "n_drops": int(masses.size),
        "masses_kg": masses.tolist(),
        "hover_thrust": hover,
        "predictor": predictor_report,
        "signals": signal_rows,
        "signals_wall_s": signals_wall,
        "wall_s": time.monotonic() - t0,
    }
    (out / "learn_report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    (out / "companion.toml").write_text(_config_fragment(str(mode), opts.method))
    _LOG.info("learned from %d drops in %.1f s → %s", masses.size, report["wall_s"], out)
    return report
