"""Faster-than-real-time factor of the in-process SITL (``python benchmarks/bench_sitl.py``).

Flies 20 s: arm, NAV_TAKEOFF to 1 m, hover, DO_GRIPPER release of 0.145 kg at 12 s, stepping
at 100 Hz and draining mocap samples and state every step as the real-time process would.
Target: ≥ 50× real time.
"""

from __future__ import annotations

import argparse
import time

from sitl import PlantConfig, SimVehicle


def fly_once(flight_s: float, step_s: float) -> float:
    """Return the wall-clock seconds one ``flight_s`` flight takes."""
    v = SimVehicle(PlantConfig(payload_mass_kg=0.145))
    v.handle_command_long(400, [1, 0, 0, 0, 0, 0, 0])
    v.handle_command_long(22, [0, 0, 0, 0, 0, 0, 1.0])
    n = round(flight_s / step_s)
    t0 = time.perf_counter()
    for i in range(n):
        if i == round(12.0 / step_s):
            v.handle_command_long(211, [1, 0, 0, 0, 0, 0, 0])
        v.step(step_s)
        v.mocap_poses()
        v.state()
        v.pop_command_acks()
    return time.perf_counter() - t0


def main() -> None:
    """CLI: print the FTRT factor (best of ``--repeat`` runs)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--flight-s", type=float, default=20.0)
    ap.add_argument("--step-s", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    walls = [fly_once(args.flight_s, args.step_s) for _ in range(args.repeat)]
    best = min(walls)
    factor = args.flight_s / best
    print(f"sitl: {args.flight_s:.0f} s flight in {best * 1e3:.1f} ms wall "
          f"(best of {args.repeat}) -> {factor:.0f}x real time "
          f"({'OK' if factor >= 50 else 'BELOW'} target 50x)")


if __name__ == "__main__":
    main()
