"""Calibration of the built-in SITL's ``px4-sih-quadx`` preset against PX4 v1.16 SIH.

The manoeuvre, on both sides, without a companion: arm, take off to 1 m, hover in Hold, then the
payload mass disappears at once (PX4: PARAM_SET ``SIH_MASS`` 1.0 + m → 1.0 kg; built-in: the
preset's hook with zero release delay). Measured on the ground-truth height:

* peak rise: the highest height within ``WINDOW_S`` after the release minus the mean height over
  the second before it, m;
* time to peak: from the release to that highest point, s;
* detrended (``dt``): the same after subtracting the straight line fitted to the height over the
  second before the release and extended past it — the estimator's wander moves the vehicle at
  a few cm/s for seconds, and this takes out the part already under way at the release.

Both are computed on the ground truth (SIH's HIL_STATE_QUATERNION; the plant) and, as a second,
much less noisy view, on the autopilot's own height estimate (PX4's LOCAL_POSITION_NED; the
preset's estimator): the controller holds its estimate, so the estimate's rise is the loop's
answer to the drop without the estimator's wander.

PX4 SIH's estimate wanders by about a decimetre within seconds (GPS height, 0.5 m noise), so one
flight is a noisy sample: each side is flown several times (``--px4-runs`` PX4 flights, real time,
~80 s each; ``--seeds`` built-in flights, faster than real time) and the table compares means.

Usage::

    PYTHONPATH=. python benchmarks/calibrate_px4_sih.py [--seeds 10] [--px4-runs 3]
        [--plant px4-sih-quadx] [--px4-json DIR] [--save-json DIR] [--vision] [--dob standard]

``--px4-rig-dirs DIR`` reads hold drops flown with the PX4 SIH rig instead
(``python -m sitl.px4sih.holddrop --work-dir DIR/<name>/work --json DIR/<name>/result.json``,
e.g. ``--estimator vision``; compare with ``--plant px4-sih-quadx-vision``); that log has no
estimate, so its "estimate" rows repeat the truth.

PX4 is flown only when ``PX4_SITL_DIR`` is set (the PX4 SITL build directory with
``bin/px4``, or the PX4-Autopilot checkout holding ``build/px4_sitl_default``); it runs as
instance 1 (API link UDP 14541) from a fresh rootfs under /tmp and is stopped after each flight.
``--px4-json DIR`` reads PX4 flights recorded earlier (``px4_*.json`` written by
``--save-json DIR``) instead of flying them. Without either, only the built-in half is printed.
``--dob standard`` adds the in-process companion drop (``companion.flight.sim_drop.fly_drop``) with
the preset and prints its L2 metric.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sitl.config import PlantConfig, load_plant_config
from sitl.vehicle import SimVehicle

WINDOW_S = 4.0
MASSES_KG = (0.095, 0.145)


@dataclass(frozen=True, slots=True)
class DropResult:
    """One drop: peak rise (m), time to peak (s), height before the release (m)."""

    rise_m: float
    t_peak_s: float
    base_m: float


def drop_metrics(t_s: Sequence[float], h_m: Sequence[float], t_release_s: float, *,
                 detrend: bool = False) -> DropResult:
    """Peak rise and time to peak of a height trace around a release at ``t_release_s``."""
    before = [(t - t_release_s, h) for t, h in zip(t_s, h_m, strict=True)
              if t_release_s - 1.0 <= t < t_release_s]
    after = [(t - t_release_s, h) for t, h in zip(t_s, h_m, strict=True)
             if t_release_s <= t <= t_release_s + WINDOW_S]
    if len(before) < 2 or not after:
        raise ValueError("the trace does not cover the release")
    base = statistics.fmean(h for _, h in before)
    if detrend:
        slope, intercept = statistics.linear_regression([t for t, _ in before],
                                                        [h for _, h in before])
        after = [(t, h - slope * t - intercept) for t, h in after]
        base = 0.0
    t_peak, h_peak = max(after, key=lambda th: th[1])
    return DropResult(h_peak - base, t_peak, base)


def _views(t_s: Sequence[float], h_m: Sequence[float], t_est_s: Sequence[float],
           h_est_m: Sequence[float], t_release_s: float) -> tuple[DropResult, ...]:
    """The three views of one flight: truth, truth detrended, estimate."""
    return (drop_metrics(t_s, h_m, t_release_s),
            drop_metrics(t_s, h_m, t_release_s, detrend=True),
            drop_metrics(t_est_s, h_est_m, t_release_s))


VIEWS = ("truth", "truth dt", "estimate")


def builtin_drop(plant: PlantConfig, mass_kg: float, *, seed: int, settle_s: float = 20.0,
                 record_s: float = 8.0) -> tuple[DropResult, ...]:
    """Fly the manoeuvre on the in-process SITL (PX4 flavour); the metrics of :data:`VIEWS`."""
    cfg = plant.model_copy(update={"payload_mass_kg": mass_kg, "seed": seed})
    v = SimVehicle(PlantConfig.model_validate(cfg.model_dump()), autopilot="px4")
    v.params.set("MIS_TAKEOFF_ALT", 1.0)
    nan = math.nan
    if v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0]) != 0:
        raise RuntimeError("the SITL refused to arm")
    if v.handle_command_long(22, [nan, 0, 0, nan, nan, nan, nan]) != 0:
        raise RuntimeError("the SITL refused the take-off")
    t_s: list[float] = []
    h_m: list[float] = []
    h_est_m: list[float] = []
    release_at = settle_s + 3.0  # ~3 s of climb, as PX4 after NAV_TAKEOFF
    t_release = math.nan
    while v.time_s < release_at + record_s:
        v.step(0.01)
        if math.isnan(t_release) and v.time_s >= release_at - 1e-9:
            v.autopilot.schedule_release("calibration")
            t_release = v.time_s
        t_s.append(v.time_s)
        h_m.append(-v.plant.z_m)
        h_est_m.append(-v.autopilot.nav_position()[2])
    return _views(t_s, h_m, t_s, h_est_m, t_release)


def px4_results(args: argparse.Namespace,
                mass_kg: float) -> list[tuple[DropResult, ...]]:
    """PX4 flights of ``mass_kg``: recorded JSON (``--px4-json``) or flown now."""
    from px4_sih_drop import Px4DropTrace, run_px4_drop

    traces: list[Px4DropTrace] = []
    if args.px4_rig_dirs is not None:
        # flights of the PX4 SIH rig's hold drop (sitl.px4sih.holddrop --work-dir DIR):
        # truth.jsonl (t_s, z_m up) and events.jsonl (release_command) on one clock
        for work in sorted(Path(args.px4_rig_dirs).glob("*/work")):
            result = json.loads((work.parent / "result.json").read_text())
            if abs(float(result.get("payload_kg", result.get("mass_kg", -1.0))) - mass_kg) > 1e-6:
                continue
            rows = [json.loads(x) for x in (work / "truth.jsonl").read_text().splitlines()]
            events = [json.loads(x) for x in (work / "events.jsonl").read_text().splitlines()]
            t_rel = next(float(e["t_s"]) for e in events if e.get("kind") == "release_command")
            tr = Px4DropTrace(mass_kg=mass_kg, t_release_s=t_rel)
            tr.t_truth_s = [float(r["t_s"]) for r in rows]
            tr.h_truth_m = [float(r["z_m"]) for r in rows]
            est = [r for r in rows if r.get("est_z_m") is not None]
            tr.t_est_s = [float(r["t_s"]) for r in est] or tr.t_truth_s
            tr.h_est_m = [float(r["est_z_m"]) for r in est] or tr.h_truth_m
            traces.append(tr)
    elif args.px4_json is not None:
        for path in sorted(Path(args.px4_json).glob("px4_*.json")):
            raw = json.loads(path.read_text())
            if abs(raw["mass_kg"] - mass_kg) < 1e-6:
                traces.append(Px4DropTrace(**raw))
    elif os.environ.get("PX4_SITL_DIR"):
        px4_dir = Path(os.environ["PX4_SITL_DIR"])
        for k in range(args.px4_runs):
            tr = run_px4_drop(px4_dir, mass_kg, instance=1, vision=args.vision,
                              ground_s=20.0 if args.vision else 45.0)
            traces.append(tr)
            if args.save_json is not None:
                out = Path(args.save_json) / f"px4_{mass_kg:.3f}_{k}.json"
                out.write_text(json.dumps(asdict(tr)))
    return [_views(tr.t_truth_s, tr.h_truth_m, tr.t_est_s, tr.h_est_m, tr.t_release_s)
            for tr in traces]


def _mean_sd(values: Sequence[float]) -> str:
    if not values:
        return "—"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.3f}±{sd:.3f}"


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: print the calibration table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--plant", default=None,
                    help="preset name or plant TOML (default: px4-sih-quadx, with --vision "
                    "px4-sih-quadx-vision)")
    ap.add_argument("--vision", action="store_true",
                    help="PX4 flies on mocap (EKF2 vision fusion) instead of SIH's GPS/baro")
    ap.add_argument("--seeds", type=int, default=10, help="built-in flights per mass")
    ap.add_argument("--px4-runs", type=int, default=3, help="PX4 flights per mass")
    ap.add_argument("--px4-json", default=None, help="read recorded PX4 flights from DIR")
    ap.add_argument("--save-json", default=None, help="write the PX4 flights to DIR")
    ap.add_argument("--px4-rig-dirs", default=None,
                    help="read PX4 hold drops of sitl.px4sih.holddrop from DIR/*/work")
    ap.add_argument("--dob", choices=("none", "standard"), default="none",
                    help="also fly the in-process companion drop with this DOB (built-in)")
    args = ap.parse_args(argv)
    if args.plant is None:
        args.plant = "px4-sih-quadx-vision" if args.vision else "px4-sih-quadx"
    plant = load_plant_config(args.plant)
    print(f"plant {args.plant}; metric window {WINDOW_S:.0f} s; mean±sd over flights")
    print(f"{'mass kg':>8} {'height':>8} {'side':>9} {'n':>3} {'peak rise m':>13}"
          f" {'t_peak s':>13} {'rise ratio':>10} {'t ratio':>8}")
    for m in MASSES_KG:
        bi_both = [builtin_drop(plant, m, seed=s) for s in range(args.seeds)]
        px_both = px4_results(args, m)
        for k, view in enumerate(VIEWS):
            bi = [pair[k] for pair in bi_both]
            px = [pair[k] for pair in px_both]
            rows = [("built-in", bi), ("PX4 SIH", px)] if px else [("built-in", bi)]
            for name, res in rows:
                rise = [r.rise_m for r in res]
                tp = [r.t_peak_s for r in res]
                ratio_r = ratio_t = ""
                if name == "built-in" and px:
                    px_rise = statistics.fmean(r.rise_m for r in px)
                    px_tp = statistics.fmean(r.t_peak_s for r in px)
                    ratio_r = f"{statistics.fmean(rise) / px_rise:.2f}"
                    ratio_t = f"{statistics.fmean(tp) / px_tp:.2f}"
                print(f"{m:8.3f} {view:>8} {name:>9} {len(res):3d} {_mean_sd(rise):>13}"
                      f" {_mean_sd(tp):>13} {ratio_r:>10} {ratio_t:>8}")
    if args.dob != "none":
        from companion.flight.sim_drop import DropFlightConfig, fly_drop

        for m in MASSES_KG:
            l2 = [fly_drop(DropFlightConfig(mass_kg=m, seed=s, dob=args.dob, plant=plant))
                  .report["l2_m"] for s in range(args.seeds)]
            print(f"companion {args.dob} DOB, built-in, {m:.3f} kg: L2 {_mean_sd(l2)} m "
                  f"({args.seeds} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
