"""``companion report LOG.mcap [--out DIR] [--json]``: drop metrics and plots from a flight log.

For every ``/event`` with ``kind == "drop_command"`` the metrics of
:mod:`companion.metrics` are computed over the 7.7 s window from the event's ``t_s``:

- altitude and reference from ``/dob`` (``z_m``, ``z_ref_m``) when it covers the window;
- otherwise altitude from ``/pose`` ``z_m`` with the reference from the event's ``z_ref_m``
  field, or, failing that, the mean altitude over the 1 s before the release (hover).

PNG plots (matplotlib, Agg backend) go to ``DIR`` (default ``<log dir>/<stem>_report``):
``altitude.png`` (the whole flight, drops marked), and per drop ``drop<i>_altitude.png``
(z and z_ref from 1 s before the release to 1 s after the window) and ``drop<i>_dob.png``
(d̂_o, d̂_l, d̂_a and u_a1, u_a2 over the same span).

Exit status: 0 report written; 1 a drop could not be evaluated; 2 the log cannot be read.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.flightlog import FlightLog, FlightLogError, read_flight_log, topic_array
from companion.metrics import (
    DROP_WINDOW_S,
    DropMetrics,
    InsufficientDataError,
    compute_drop_metrics,
)

__all__ = ["DropResult", "add_arguments", "drop_results", "run", "write_plots"]

_log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass
class DropResult:
    """Metrics of one ``drop_command`` event (``metrics`` is None when ``error`` is set)."""

    index: int
    t_release_s: float
    event: dict[str, Any]
    source: str
    metrics: DropMetrics | None = None
    error: str | None = None
    logged_report: dict[str, Any] | None = field(default=None)

    def as_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary."""
        return {
            "index": self.index,
            "t_release_s": self.t_release_s,
            "mass_kg": self.event.get("mass_kg"),
            "dob": self.event.get("dob"),
            "source": self.source,
            "metrics": self.metrics.as_dict() if self.metrics else None,
            "error": self.error,
            "logged_report": self.logged_report,
        }


def _altitude_series(
    log: FlightLog, t_release_s: float, event: dict[str, Any]
) -> tuple[str, FloatArray, FloatArray, FloatArray | float]:
    """(source, t, z, z_ref) for the metric; see the module docstring."""
    t_dob, z_dob = topic_array(log, "/dob", "z_m")
    if t_dob.size and t_dob[0] <= t_release_s and t_dob[-1] >= t_release_s + DROP_WINDOW_S - 0.02:
        _, ref_dob = topic_array(log, "/dob", "z_ref_m")
        if np.all(np.isfinite(ref_dob)):
            return "/dob", t_dob, z_dob, ref_dob
    t_pose, z_pose = topic_array(log, "/pose", "z_m")
    ref = event.get("z_ref_m")
    if isinstance(ref, int | float):
        return "/pose", t_pose, z_pose, float(ref)
    before = (t_pose >= t_release_s - 1.0) & (t_pose < t_release_s)
    hover = float(np.nanmean(z_pose[before])) if np.any(before) else float("nan")
    return "/pose+hover_ref", t_pose, z_pose, hover


def drop_results(log: FlightLog) -> list[DropResult]:
    """Metrics of every drop event in ``log``, in time order."""
    events = [(t, m) for t, m in log.get("/event", []) if m.get("kind") == "drop_command"]
    reports = [m for _, m in log.get("/drop_report", [])]
    out: list[DropResult] = []
    for i, (t_rel, event) in enumerate(sorted(events, key=lambda e: e[0])):
        source, t, z, ref = _altitude_series(log, t_rel, event)
        result = DropResult(i, t_rel, event, source)
        if i < len(reports):
            result.logged_report = reports[i]
        try:
            result.metrics = compute_drop_metrics(t, z, ref, t_release_s=t_rel)
        except (InsufficientDataError, ValueError) as exc:
            result.error = str(exc)
        out.append(result)
    return out


def _span(t: FloatArray, *arrays: FloatArray, lo: float, hi: float) -> list[FloatArray]:
    sel = (t >= lo) & (t <= hi)
    return [t[sel], *(a[sel] for a in arrays)]


def write_plots(log: FlightLog, results: list[DropResult], out_dir: Path) -> list[Path]:
    """Write the PNG plots (see the module docstring); returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    t_pose, z_pose = topic_array(log, "/pose", "z_m")
    t_dob, _z_dob = topic_array(log, "/dob", "z_m")
    _, ref_dob = topic_array(log, "/dob", "z_ref_m")
    fig, ax = plt.subplots(figsize=(10, 4))
    if t_pose.size:
        ax.plot(t_pose, z_pose, lw=0.8, label="z (pose)")
    if t_dob.size:
        ax.plot(t_dob, ref_dob, lw=0.8, ls="--", label="z_ref (dob)")
    for r in results:
        ax.axvline(r.t_release_s, color="k", lw=0.6, ls=":")
    ax.set(xlabel="t (s, monotonic)", ylabel="altitude (m)", title="flight altitude")
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    written.append(out_dir / "altitude.png")
    fig.savefig(written[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    signals = {
        name: topic_array(log, "/dob", name)[1]
        for name in ("d_hat_o", "d_hat_l", "d_hat_a", "u_a1", "u_a2")
    }
    for r in results:
        lo, hi = r.t_release_s - 1.0, r.t_release_s + DROP_WINDOW_S + 1.0
        source, t, z, ref = _altitude_series(log, r.t_release_s, r.event)
        ref_arr = np.broadcast_to(np.asarray(ref, dtype=np.float64), t.shape)
        ts, zs, refs = _span(t, z, ref_arr, lo=lo, hi=hi)
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(ts - r.t_release_s, zs, label=f"z ({source})")
        ax.plot(ts - r.t_release_s, refs, ls="--", label="z_ref")
        ax.axvspan(0.0, DROP_WINDOW_S, color="0.9", label="metric window")
        title = f"drop {r.index}: dob {r.event.get('dob')}, {r.event.get('mass_kg')} kg"
        if r.metrics:
            title += f" — l2 {r.metrics.l2_m:.3f} m, max {r.metrics.max_dev_m:.3f} m"
        ax.set(xlabel="t − t_release (s)", ylabel="altitude (m)", title=title)
        ax.legend(loc="best")
        ax.grid(True, alpha=0.3)
        written.append(out_dir / f"drop{r.index}_altitude.png")
        fig.savefig(written[-1], dpi=110, bbox_inches="tight")
        plt.close(fig)

        if not t_dob.size:
            continue
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
        spans = dict(zip(signals, _span(t_dob, *signals.values(), lo=lo, hi=hi)[1:], strict=True))
        t_rel = _span(t_dob, lo=lo, hi=hi)[0] - r.t_release_s
        for name in ("d_hat_o", "d_hat_l", "d_hat_a"):
            ax1.plot(t_rel, spans[name], label=name)
        for name in ("u_a1", "u_a2"):
            ax2.plot(t_rel, spans[name], label=name)
        ax1.set(ylabel="DOB-channel units", title=f"drop {r.index}: DOB signals")
        ax2.set(xlabel="t − t_release (s)", ylabel="DOB-channel units")
        for a in (ax1, ax2):
            a.axvline(0.0, color="k", lw=0.6, ls=":")
            a.legend(loc="best")
            a.grid(True, alpha=0.3)
        written.append(out_dir / f"drop{r.index}_dob.png")
        fig.savefig(written[-1], dpi=110, bbox_inches="tight")
        plt.close(fig)
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``companion report``."""
    parser.add_argument("log", type=Path, help="flight log (.mcap); rotated files are followed")
    parser.add_argument("--out", type=Path, default=None, help="plot directory")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``companion report``."""
    path: Path = args.log
    try:
        log = read_flight_log(path)
    except (OSError, FlightLogError) as exc:
        print(f"companion report: cannot read {path}: {exc}")
        return 2
    results = drop_results(log)
    out_dir: Path = args.out or path.with_name(f"{path.stem}_report")
    plots = [] if args.no_plots else write_plots(log, results, out_dir)
    if args.json:
        print(
            json.dumps(
                {
                    "log": [str(p) for p in log.paths],
                    "truncated": log.truncated,
                    "drops": [r.as_dict() for r in results],
                    "plots": [str(p) for p in plots],
                }
            )
        )
    else:
        counts = ", ".join(f"{t} {len(v)}" for t, v in sorted(log.items()))
        note = " (truncated: read up to the last complete chunk)" if log.truncated else ""
        print(f"{', '.join(str(p) for p in log.paths)}{note}: {counts}")
        if not results:
            print("no drop_command events")
        for r in results:
            head = (
                f"drop {r.index} at t={r.t_release_s:.3f} s (dob {r.event.get('dob')}, "
                f"{r.event.get('mass_kg')} kg, from {r.source}):"
            )
            if r.metrics is None:
                print(f"{head} not evaluated: {r.error}")
            else:
                m = r.metrics
                print(
                    f"{head} l2_m={m.l2_m:.4f} max_dev_m={m.max_dev_m:.4f} "
                    f"ss_err_m={m.ss_err_m:.4f} (t_max={m.t_max_dev_s:.2f} s)"
                )
        for p in plots:
            print(f"wrote {p}")
    return 1 if any(r.metrics is None for r in results) else 0
