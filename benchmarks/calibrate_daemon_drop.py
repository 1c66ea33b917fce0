"""Calibration of the built-in SITL against PX4 SIH with the daemon flying: the drop response.

The manoeuvre is the experiment's step 6 (:mod:`companion.experiment.fullstack`): the daemon
takes off to 1 m, enters offboard in ``--mode`` (position: the daemon streams position
setpoints and PX4's own position controller flies; thrust: the daemon's controller), hovers,
and releases the payload with the DOB setting of the case (``none`` or ``standard``). Per
flight it records:

* ``l2_m``: the daemon's drop report;
* ``rise_m`` / ``t_peak_s``: the highest mocap height within ``WINDOW_S`` (4 s) after the drop
  command minus the mean over the second before it, and when (s after the command) — the
  same definition as ``benchmarks/calibrate_px4_sih.py`` and ``sitl.px4sih.peak``;
* on PX4 the rig's ground truth peak over the same window (``truth_rise_m``), and with
  ``--ulog`` PX4's own log of the flight (EKF2's z/vz, the velocity and thrust setpoints, the
  hover-thrust estimate) is kept beside the result.

Three sides, one JSON file per flight in ``--out``:

* ``--stack px4``: PX4 v1.16 SIH through the rig (needs ``PX4_SITL_DIR``; instance
  ``--instance``), real time, one flight at a time;
* ``--stack full``: the built-in SITL (``--plant``) through the same daemon and mission
  client, real time;
* ``--stack sim``: the built-in SITL in-process (``companion.flight.sim_drop.fly_drop``, the
  daemon's control law), much faster than real time — many seeds.

Both stacks fly the same design file (``--design``, e.g. the experiment's
``artefacts/design/design.json`` of the mode), so the standard-DOB l2 differs only by the
vehicle. ``--summary PX4_DIR BUILTIN_DIR`` prints the table (mean ± sd, n, ratios)::

    PX4_SITL_DIR=… python benchmarks/calibrate_daemon_drop.py --stack px4 --mode position \\
        --runs 4 --design OUT/artefacts/design/design.json --out cal/px4-position
    python benchmarks/calibrate_daemon_drop.py --stack sim --mode position --runs 30 \\
        --plant px4-sih-quadx-vision --design … --out cal/sim-position
    python benchmarks/calibrate_daemon_drop.py --summary cal/px4-position cal/sim-position
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

WINDOW_S = 4.0
HOVER_S = 5.0  # s before the drop command over which the hover's height SD is taken
MASSES_KG = (0.095, 0.145)
DOBS = ("none", "standard")


def peak_after(
    t_s: Sequence[float], z_m: Sequence[float], t0_s: float, window_s: float = WINDOW_S
) -> tuple[float, float]:
    """Peak rise (m) and time to peak (s) of ``z_m`` (up) after ``t0_s``: the maximum within
    ``window_s`` minus the mean over the second before."""
    t = np.asarray(t_s, dtype=float) - t0_s
    z = np.asarray(z_m, dtype=float)
    before = (t >= -1.0) & (t < 0.0)
    after = (t >= 0.0) & (t <= window_s)
    if not before.any() or not after.any():
        return math.nan, math.nan
    i = int(np.argmax(np.where(after, z, -np.inf)))
    return float(z[i] - z[before].mean()), float(t[i])


def log_metrics(log_path: Path) -> dict[str, Any]:
    """Peak of the mocap height in a daemon/in-process flight log, from its drop command."""
    from companion.flightlog import read_flight_log

    lg = read_flight_log(log_path)
    drops = [m for _, m in lg.get("/event", []) if m.get("kind") == "drop_command"]
    if not drops:
        return {}
    t0 = float(drops[0].get("sent_t_s") or drops[0]["t_s"])
    poses = [m for _, m in lg.get("/pose", [])]
    rise, tp = peak_after([float(m["t_s"]) for m in poses], [float(m["z_m"]) for m in poses], t0)
    out: dict[str, Any] = {"rise_m": rise, "t_peak_s": tp}
    t = np.array([float(m["t_s"]) for m in poses]) - t0
    z = np.array([float(m["z_m"]) for m in poses])
    seen = t[(t >= -1.0) & (t <= WINDOW_S)]
    # the longest gap between mocap frames around the peak (a loaded machine can stall the
    # daemon; a gap there may hide the peak)
    out["peak_window_gap_s"] = float(np.diff(seen).max()) if seen.size > 1 else math.inf
    hover = (t >= -HOVER_S) & (t < 0.0)
    if hover.any():  # the hover's own wander before the drop
        out["hover_sd_m"] = float(z[hover].std())
    tel = [m for _, m in lg.get("/telemetry", []) if m.get("z_ned_m") is not None]
    if tel:  # the autopilot's own height (PX4: EKF2's LOCAL_POSITION_NED)
        r, t = peak_after([float(m["t_s"]) for m in tel], [-float(m["z_ned_m"]) for m in tel], t0)
        out.update(est_rise_m=r, est_t_peak_s=t)
    return out


def _design(path: Path | None, mode: str) -> Any:
    """The mode's design from ``path``; ``None`` (the daemon's built-in design) without one."""
    from companion.experiment.steps import load_design
    from companion.wire.mission import ActuationMode

    return None if path is None else load_design(path, ActuationMode(mode))


def fly_sim(
    args: argparse.Namespace, mass_kg: float, dob: str, seed: int, out: Path
) -> dict[str, Any]:
    """One in-process flight; its log beside the JSON."""
    from companion.flight.sim_drop import DropFlightConfig, fly_drop
    from companion.wire.mission import ActuationMode, DobSetting
    from sitl.config import load_plant_config

    log = out / f"m{mass_kg:.3f}_{dob}_s{seed}.mcap"
    f = fly_drop(
        DropFlightConfig(
            mass_kg=mass_kg,
            seed=seed,
            mode=ActuationMode(args.mode),
            dob=DobSetting(dob),
            plant=load_plant_config(args.plant),
            design=_design(args.design, args.mode),
            settle_s=args.settle_s,
        ),
        log_path=log,
    )
    return {"l2_m": f.report["l2_m"], **log_metrics(log)}


def fly_stack(
    args: argparse.Namespace, mass_kg: float, dob: str, seed: int, out: Path
) -> dict[str, Any]:
    """One flight through the daemon (``--stack full`` or ``px4``)."""
    from companion.experiment.fullstack import FullStackOptions, fly_case_full
    from companion.experiment.pipeline import PX4_MPC_THR_HOVER
    from companion.experiment.simstack import Case
    from companion.wire.mission import DobSetting
    from sitl.config import load_plant_config

    px4 = args.stack == "px4"
    rig_args: tuple[str, ...] = ("--instance", str(args.instance))
    if px4 and args.ulog:
        rig_args += ("--ulog", "--param", "SDLOG_PROFILE=17")  # default + high rate
    opts = FullStackOptions(
        design_file=args.design,
        plant=load_plant_config(args.plant),
        seeds={mass_kg: seed},
        mode=args.mode,
        autopilot="px4",
        weights=args.weights,
        work_dir=out / "work",
        log_dir=out / "logs",
        hover_thrust=PX4_MPC_THR_HOVER if px4 else 0.5,
        parallel=1,
        vehicle="px4" if px4 else "builtin",
        settle_s=args.settle_s,
        rig_args=rig_args,
    )
    case = Case(mass_kg=mass_kg, dob=DobSetting(dob))
    res = fly_case_full(case, opts)
    rec: dict[str, Any] = {"l2_m": res.l2_m, "max_dev_m": res.max_dev_m, **res.health}
    if res.log and Path(res.log).exists():
        rec.update(log_metrics(Path(res.log)))
        dst = out / f"m{mass_kg:.3f}_{dob}_s{seed}.mcap"
        Path(res.log).replace(dst)
    work = out / "work" / case.name
    if px4:
        truth = [json.loads(x) for x in (work / "truth.jsonl").read_text().splitlines()]
        drops = [json.loads(x) for x in (work / "events.jsonl").read_text().splitlines()]
        t_rel = next(
            (float(e["t_s"]) for e in drops if e.get("kind") == "release_command"), math.nan
        )
        r, t = peak_after([float(x["t_s"]) for x in truth], [float(x["z_m"]) for x in truth], t_rel)
        rec.update(truth_rise_m=r, truth_t_peak_s=t)
        ulogs = sorted((work / "px4-rootfs").rglob("*.ulg"))
        if ulogs:
            dst_u = out / f"m{mass_kg:.3f}_{dob}_s{seed}.ulg"
            ulogs[-1].replace(dst_u)
            rec["ulog"] = str(dst_u)
    return rec


MAX_PEAK_GAP_S = 0.25  # s, the daemon's own limit for its drop metrics (max_gap_s)


def load_results(d: Path, metric: str) -> dict[tuple[float, str], list[dict[str, Any]]]:
    """The flights of a result directory by (mass, DOB) that count for ``metric``: for
    ``l2_m`` the flights the daemon completed (a refused one, one aborted by a gap in the
    mocap inside its window, a failsafe have none); for the peak (``rise_m``) those whose
    mocap has no gap over :data:`MAX_PEAK_GAP_S` from 1 s before the drop to the window's end."""
    out: dict[tuple[float, str], list[dict[str, Any]]] = {}
    for p in sorted(d.glob("m*.json")):
        r = json.loads(p.read_text())
        if not math.isfinite(r.get(metric, math.nan)):
            continue
        if metric == "rise_m" and r.get("peak_window_gap_s", math.inf) > MAX_PEAK_GAP_S:
            continue
        out.setdefault((r["mass_kg"], r["dob"]), []).append(r)
    return out


def _ms(v: list[float]) -> str:
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{statistics.fmean(v):.3f} ± {sd:.3f}"


def summarise(px4_dir: Path, builtin_dir: Path) -> None:
    """Print the calibration table of two result directories (markdown)."""
    px, bi = load_results(px4_dir, "rise_m"), load_results(builtin_dir, "rise_m")
    px_l2, bi_l2 = load_results(px4_dir, "l2_m"), load_results(builtin_dir, "l2_m")
    print(
        f"PX4: {px4_dir}; built-in: {builtin_dir}; peak within {WINDOW_S:.0f} s of the drop "
        "command (mocap z); mean ± sd (n flights)"
    )
    print(
        "| kg | no-DOB peak rise m: built-in | PX4 | time to peak s: built-in | PX4 "
        "| ratio rise / time | standard-DOB l2 m: built-in | PX4 | l2 ratio "
        "| hover z sd m (no DOB): built-in | PX4 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for m in MASSES_KG:
        bn, pn = bi.get((m, "none"), []), px.get((m, "none"), [])
        bs, ps = bi_l2.get((m, "standard"), []), px_l2.get((m, "standard"), [])
        if not (bn and pn and bs and ps):
            print(f"| {m} | incomplete: {len(bn)} {len(pn)} {len(bs)} {len(ps)} |")
            continue

        def mean(rs: list[dict[str, Any]], k: str) -> float:
            return statistics.fmean(r[k] for r in rs)

        def col(rs: list[dict[str, Any]], k: str) -> str:
            return f"{_ms([r[k] for r in rs])} ({len(rs)})"

        rr = mean(bn, "rise_m") / mean(pn, "rise_m")
        rt = mean(bn, "t_peak_s") / mean(pn, "t_peak_s")
        rl = mean(bs, "l2_m") / mean(ps, "l2_m")
        print(
            f"| {m} | {col(bn, 'rise_m')} | {col(pn, 'rise_m')} "
            f"| {_ms([r['t_peak_s'] for r in bn])} | {_ms([r['t_peak_s'] for r in pn])} "
            f"| {rr:.2f} / {rt:.2f} | {col(bs, 'l2_m')} "
            f"| {col(ps, 'l2_m')} | {rl:.2f} | {_ms([r.get('hover_sd_m', math.nan) for r in bn])} "
            f"| {_ms([r.get('hover_sd_m', math.nan) for r in pn])} |"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """CLI (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--stack", choices=("px4", "full", "sim"), default="sim")
    ap.add_argument("--mode", choices=("position", "thrust"), default="position")
    ap.add_argument("--plant", default="px4-sih-quadx-vision", help="built-in preset or TOML")
    ap.add_argument("--design", type=Path, help="design JSON (the experiment's step 2)")
    ap.add_argument(
        "--weights",
        type=Path,
        default=Path("predictor-unused.npz"),
        help="predictor weights the daemon is configured with (unused: no hybrid)",
    )
    ap.add_argument("--runs", type=int, default=3, help="flights per mass and DOB setting")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--masses", default="0.095,0.145")
    ap.add_argument("--dobs", default="none,standard")
    ap.add_argument("--settle-s", type=float, default=8.0, help="hover before the drop, s")
    ap.add_argument("--instance", type=int, default=0, help="PX4 instance (--stack px4)")
    ap.add_argument("--ulog", action="store_true", help="keep PX4's ULog of each flight")
    ap.add_argument("--out", type=Path, help="result directory")
    ap.add_argument("--recompute", type=Path, help="redo the log metrics of DIR's flights")
    ap.add_argument("--summary", nargs=2, type=Path, metavar=("PX4_DIR", "BUILTIN_DIR"))
    args = ap.parse_args(argv)
    if args.summary:
        summarise(*args.summary)
        return 0
    if args.recompute:
        for path in sorted(args.recompute.glob("m*.json")):
            log = path.with_suffix(".mcap")
            if log.exists():
                rec = json.loads(path.read_text())
                rec.update(log_metrics(log))
                path.write_text(json.dumps(rec, indent=1, default=str))
        return 0
    if args.design is None or args.out is None:
        ap.error("--design and --out are needed to fly")
    args.out.mkdir(parents=True, exist_ok=True)
    masses = [float(x) for x in args.masses.split(",")]
    dobs = args.dobs.split(",")
    fly = fly_sim if args.stack == "sim" else fly_stack
    for k in range(args.runs):
        seed = args.first_seed + k
        for m in masses:
            for dob in dobs:
                path = args.out / f"m{m:.3f}_{dob}_s{seed}.json"
                if path.exists():
                    continue
                t0 = time.monotonic()
                try:
                    rec = fly(args, m, dob, seed, args.out)
                except Exception as exc:  # one failed flight must not lose the others
                    rec = {"error": repr(exc)}
                rec.update(
                    mass_kg=m,
                    dob=dob,
                    seed=seed,
                    stack=args.stack,
                    mode=args.mode,
                    plant=args.plant,
                    wall_s=round(time.monotonic() - t0, 1),
                )
                path.write_text(json.dumps(rec, indent=1, default=str))
                print(
                    f"{path.name}: l2 {rec.get('l2_m', math.nan):.3f} rise "
                    f"{rec.get('rise_m', math.nan):.3f} at {rec.get('t_peak_s', math.nan):.2f} s"
                    f" ({rec['wall_s']} s) {rec.get('error', '')}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
