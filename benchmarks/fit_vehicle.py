"""Fit the hybrid DOB to a vehicle from nothing, through the product's own commands, and
measure it: the procedure of docs/fit-your-vehicle.md, flown end to end.

Per actuation mode, every flight on a fresh vehicle (the payload hooked again) with a fresh
daemon, all in separate processes on loopback:

1. ``python -m mission identify`` from a hover with a payload hooked → ``companion identify``
   → DESIGN.json (P̂, Q, M of this vehicle);
2. three standard drops at three masses → ``companion learn LOGS --design DESIGN.json``;
3. none / standard / hybrid at one mass of step 2 and one mass not flown, the daemon running
   ``companion run --config base.toml --config fit/companion.toml``;
4. with ``--refine``: three hybrid drops at one mass from a fit 30 % off in mass
   (``companion learn --predictor-scale 0.7``, ``predictor.refine_after_drop``).

``--stack px4`` flies PX4 v1.16 SIH (:mod:`sitl.px4sih`, needs ``PX4_SITL_DIR``);
``--stack builtin`` the built-in SITL (``--plant`` preset or file). Prints one table per mode
and writes every reply to ``OUT/results.json``.

    PX4_SITL_DIR=… python benchmarks/fit_vehicle.py --stack px4 --mode thrust --out /tmp/fit
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sitl.process import (  # noqa: E402
    SitlHandle,
    child_env,
    free_tcp_port,
    running_sitl,
    stop_process,
    wait_for_line,
)

TRAIN_MASSES_KG = (0.07, 0.12, 0.17)
FLOWN_MASS_KG = 0.12
NEW_MASS_KG = 0.145
#: Outcomes of a starved machine or a wandering estimator: the flight is flown again.
RETRY_CODES = frozenset({"failsafe", "aborted", "not_hovering", "not_offboard", "preflight"})


@contextlib.contextmanager
def vehicle(
    args: argparse.Namespace, work: Path, payload_kg: float
) -> Iterator[tuple[SitlHandle, Callable[[], object]]]:
    """The vehicle with ``payload_kg`` hooked; yields (handle, wait until it can arm)."""
    env = child_env()
    env.setdefault("OMP_NUM_THREADS", "1")
    if args.stack == "px4":
        from sitl.px4sih.process import running_px4_sih, wait_px4_ready

        with running_px4_sih(
            instance=args.instance,
            payload_kg=payload_kg,
            events=work / "events.jsonl",
            truth_log=work / "truth.jsonl",
            rootfs=work / "px4-rootfs",
            stderr_path=work / "vehicle.log",
            env=env,
        ) as h:
            yield h, lambda: wait_px4_ready(h, timeout_s=60.0)
        return
    plant = work / "plant.toml"
    base = f'preset = "{args.plant}"\n' if args.plant else ""
    plant.write_text(f"{base}payload_mass_kg = {payload_kg}\n")
    with running_sitl(
        plant=plant, events=work / "events.jsonl", stderr_path=work / "vehicle.log", env=env
    ) as h:
        yield h, lambda: None


@contextlib.contextmanager
def daemon(
    args: argparse.Namespace,
    vh: tuple[SitlHandle, Callable[[], object]],
    work: Path,
    configs: tuple[Path, ...],
    extra: str,
) -> Iterator[str]:
    """A daemon on the vehicle; yields its mission endpoint."""
    h, wait_ready = vh
    # the release check weighs the vehicle: the PX4 rig's SIH airframe is 1.0 kg without payload
    mass = "vehicle_mass_kg = 1.0\n" if args.stack == "px4" else ""
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = work / "daemon.toml"
    cfg.write_text(
        f'[vehicle]\nmavlink_url = "{h.mavsdk_url}"\nautopilot = "px4"\n'
        f'[zenoh]\nconnect = ["{h.zenoh_endpoint}"]\nlisten = ["{listen}"]\n'
        f'[control]\nmode = "{args.mode}"\n{mass}'
        f'[log]\ndirectory = "{work / "logs"}"\n[state]\ndirectory = "{work / "state"}"\n'
        "[auth]\nrequired = false\n[payload]\nassume_attached_on_start = true\n"
        f"[hover]\nsettle_s = 8.0\n{extra}"
    )
    argv = [sys.executable, "-m", "companion", "run", "--config", str(cfg)]
    for c in configs:
        argv += ["--config", str(c)]
    with (work / "daemon.log").open("w") as err:
        p = subprocess.Popen(argv, cwd=REPO, env=child_env(), stdout=subprocess.PIPE,
                             stderr=err, text=True)  # fmt: skip
    try:
        if wait_for_line(p, "companion ready", 90.0) is None:
            raise RuntimeError(f"daemon did not start; see {work / 'daemon.log'}")
        wait_ready()  # PX4's EKF needs the poses the daemon forwards before it can arm
        yield listen
    finally:
        stop_process(p)


def mission(listen: str, *cmd: str, timeout_s: float = 120.0) -> dict[str, Any]:
    p = subprocess.run(
        [sys.executable, "-m", "mission", *cmd, "--json", "--connect", listen,
         "--timeout", str(timeout_s)],
        capture_output=True, text=True, cwd=REPO, timeout=timeout_s + 30, env=child_env(),
    )  # fmt: skip
    lines = p.stdout.strip().splitlines()
    if not lines:
        return {"accepted": False, "code": "no_reply", "error": p.stderr[-500:]}
    return dict(json.loads(lines[-1]))


def fly(
    args: argparse.Namespace,
    work: Path,
    payload_kg: float,
    command: tuple[str, ...],
    configs: tuple[Path, ...] = (),
    extra: str = "",
) -> tuple[dict[str, Any], list[Path]]:
    """Take off, run ``command`` (a drop or identify), land; (reply, logs). Flown again (up
    to ``args.attempts``) when the outcome is one of :data:`RETRY_CODES`."""
    reply: dict[str, Any] = {}
    for attempt in range(args.attempts):
        w = work / f"try{attempt}"
        if w.exists():  # a fresh vehicle, daemon state and log directory for every flight
            shutil.rmtree(w)
        w.mkdir(parents=True)
        t0 = time.monotonic()
        with vehicle(args, w, payload_kg) as vh, daemon(args, vh, w, configs, extra) as listen:
            r = mission(listen, "takeoff", "1.0")
            if r.get("accepted") and r.get("completed", True):
                reply = mission(listen, *command)
                mission(listen, "land")
            else:
                reply = r
        logs = sorted((w / "logs").glob("*.mcap"))
        print(f"  {work.name} try {attempt}: {reply.get('code')} "
              f"l2={reply.get('l2_m')} ({time.monotonic() - t0:.0f} s)", flush=True)  # fmt: skip
        if reply.get("completed") and logs:
            return reply, logs
        if reply.get("code") not in RETRY_CODES and reply.get("code") != "no_reply":
            break
    raise RuntimeError(f"{work.name}: no complete flight: {reply}")


def run(cmd: list[str]) -> str:
    """``companion CMD``; its stdout (printed)."""
    p = subprocess.run([sys.executable, "-m", "companion", *cmd], capture_output=True, text=True,
                       cwd=REPO, env=child_env(), timeout=900)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(f"companion {cmd[0]} failed ({p.returncode}): "
                           f"{p.stdout[-2000:]}{p.stderr[-3000:]}")  # fmt: skip
    print(p.stdout[-3000:], flush=True)
    return p.stdout


_REFINE = "[predictor]\nrefine_after_drop = true\n"


def refine(args: argparse.Namespace, out: Path, design: Path, train_logs: list[Path]) -> list[Any]:
    """Three hybrid drops at one mass from a fit 30 % off in mass, refining after each; the
    refined signals live in the fit's cache, so they carry from flight to flight."""
    print("4. refinement from a fit 30 % off", flush=True)
    fit07 = out / "fit07"
    run(["learn", *map(str, train_logs), "--design", str(design), "--out", str(fit07),
         "--json", "--predictor-scale", "0.7"])  # fmt: skip
    l2 = []
    for j in range(3):
        r, _ = fly(args, out / f"refine_{j}", FLOWN_MASS_KG,
                   ("drop", str(FLOWN_MASS_KG), "--dob", "hybrid"),
                   (fit07 / "companion.toml",), _REFINE)  # fmt: skip
        l2.append(r.get("l2_m"))
    return l2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stack", choices=("px4", "builtin"), default="builtin")
    ap.add_argument("--plant", default=None, help="built-in SITL preset")
    ap.add_argument("--mode", choices=("thrust", "position"), default="thrust")
    ap.add_argument("--instance", type=int, default=0, help="PX4 instance")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--identify-s", type=float, default=30.0)
    ap.add_argument("--identify-amplitude", default=None,
                    help="excitation ±amplitude (default: the daemon's)")  # fmt: skip
    ap.add_argument("--attempts", type=int, default=3)
    ap.add_argument("--refine", action="store_true", help="also the refinement flights")
    ap.add_argument("--refine-only", action="store_true",
                    help="only step 4, reusing the design and drops in --out")  # fmt: skip
    args = ap.parse_args()
    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"stack": args.stack, "mode": args.mode, "flights": 0}
    t_start = time.monotonic()

    if args.refine_only:
        design = out / "design.json"
        train_logs = [sorted((out / f"train_{m:.3f}").glob("try*/logs/*.mcap"))[-1]
                      for m in TRAIN_MASSES_KG]  # fmt: skip
        results["refine_l2_m"] = refine(args, out, design, train_logs)
        (out / "results-refine.json").write_text(json.dumps(results, indent=2, default=str))
        l2 = results["refine_l2_m"]
        print("refinement l2:", l2, "third/first", round(l2[2] / l2[0], 3))
        return
    print(f"[{args.stack} {args.mode}] 1. identification flight", flush=True)
    amplitude = () if args.identify_amplitude is None else ("--amplitude", args.identify_amplitude)
    command = ("identify", "--duration-s", str(args.identify_s), *amplitude)
    ident, ident_logs = fly(args, out / "identify", FLOWN_MASS_KG, command)
    results["identify"] = ident
    design = out / "design.json"
    run(["identify", *map(str, ident_logs), "--out", str(design),
         "--json", str(out / "identify_report.json")])  # fmt: skip
    results["design"] = json.loads((out / "identify_report.json").read_text())
    results["flights"] += 1

    print("2. three standard drops", flush=True)
    uses_design = out / "design.toml"  # a config fragment: fly the identified design
    uses_design.write_text(f'[control]\ndesign_file = "{design}"\n')
    train_logs = []
    for m in TRAIN_MASSES_KG:
        r, logs = fly(args, out / f"train_{m:.3f}", m, ("drop", str(m), "--dob", "standard"),
                      (uses_design,))  # fmt: skip
        results[f"train_{m:.3f}"] = r
        train_logs.append(logs[-1])
        results["flights"] += 1
    fit = out / "fit"
    learned = run(["learn", *map(str, train_logs), "--design", str(design),
                   "--out", str(fit), "--json"])  # fmt: skip
    results["learn"] = json.loads(learned.strip().splitlines()[-1])
    fragment = fit / "companion.toml"

    print("3. none / standard / hybrid", flush=True)
    table = []
    for m in (FLOWN_MASS_KG, NEW_MASS_KG):
        row: dict[str, Any] = {"mass_kg": m, "flown_in_fit": m in TRAIN_MASSES_KG}
        for dob in ("none", "standard", "hybrid"):
            r, _ = fly(args, out / f"eval_{m:.3f}_{dob}", m, ("drop", str(m), "--dob", dob),
                       (fragment,))  # fmt: skip
            results[f"eval_{m:.3f}_{dob}"] = r
            row[dob] = (r.get("l2_m"), r.get("max_dev_m"))
            results["flights"] += 1
        table.append(row)
    results["table"] = table

    if args.refine:
        results["refine_l2_m"] = refine(args, out, design, train_logs)
        results["flights"] += 3
    results["wall_s"] = round(time.monotonic() - t_start, 1)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))

    print(f"\n{args.stack} {args.mode}: {results['flights']} flights ({3} drops to fit), "
          f"{results['wall_s']:.0f} s")  # fmt: skip
    print("| kg | flown in fit | none l2 / max | standard l2 / max | hybrid l2 / max | hyb/std |")
    print("|---|---|---|---|---|---|")
    for row in table:
        n, s, h = row["none"], row["standard"], row["hybrid"]
        ratio = h[0] / s[0] if h[0] and s[0] else float("nan")
        print(f"| {row['mass_kg']} | {'yes' if row['flown_in_fit'] else 'no'} | "
              f"{n[0]:.3f} / {n[1]:.3f} | {s[0]:.3f} / {s[1]:.3f} | {h[0]:.3f} / {h[1]:.3f} | "
              f"{ratio:.2f} |")  # fmt: skip
    if args.refine:
        l2 = results["refine_l2_m"]
        print("refinement l2:", l2, "third/first", round(l2[2] / l2[0], 3))


if __name__ == "__main__":
    main()
