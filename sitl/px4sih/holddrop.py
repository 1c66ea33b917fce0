"""``python -m sitl.px4sih.holddrop``: a payload drop with no companion at all, PX4 in Hold.

The reference for what the DOB has to beat: PX4's own controllers alone. The rig
(:class:`~sitl.px4sih.rig.Px4SihRig`, in this process) starts PX4 with the payload hooked;
its ground link arms, takes off to ``--alt-m`` (``MIS_TAKEOFF_ALT``) and PX4 holds there
(Hold, its position controller on its own estimate). After ``--settle-s`` the rig drops the
payload (``SIH_MASS`` = vehicle mass) and records SIH's true altitude for ``--window-s``;
then PX4 lands. With ``--estimator vision`` the rig forwards its mocap poses to PX4 as
VISION_POSITION_ESTIMATE (what the companion does in flight); with ``gps`` PX4 flies on
SIH's GNSS, barometer and magnetometer.

Prints one JSON object (also written to ``--json``): the peak rise (m) and time to peak (s)
after the release (:func:`sitl.px4sih.peak.release_peak`), the SD of the true altitude and of
PX4's estimate over the settle, and the options.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sitl.process import free_tcp_port
from sitl.px4sih.launcher import start_rig_command
from sitl.px4sih.peak import release_peak
from sitl.px4sih.rig import Px4SihRig, RigConfig

_log = logging.getLogger("sitl.px4sih.holddrop")

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_COMPONENT_ARM_DISARM = 400
#: PX4 custom_mode of AUTO.LOITER (Hold): main mode 4 in bits 16-23, sub mode 3 in 24-31.
PX4_MODE_HOLD = (4 << 16) | (3 << 24)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.px4sih.holddrop",
                                description=__doc__.split("\n")[0])  # fmt: skip
    a = p.add_argument
    a("--payload-kg", type=float, default=0.145)
    a("--vehicle-mass-kg", type=float, default=1.0)
    a("--estimator", choices=("vision", "gps"), default="gps")
    a("--alt-m", type=float, default=1.0, help="take-off altitude (MIS_TAKEOFF_ALT), m")
    a("--settle-s", type=float, default=15.0, help="hold before the drop, s")
    a("--window-s", type=float, default=7.7, help="recorded after the drop, s")
    a("--instance", type=int, default=0)
    a("--seed", type=int, default=0)
    a("--work-dir", type=Path, default=None, help="rootfs, truth log, events (default: temp)")
    a("--json", type=Path, default=None, help="also write the result here")
    a("-v", "--verbose", action="count", default=0)
    return p


def _wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.05)


def fly(args: argparse.Namespace, sitl_dir: Path, work: Path) -> dict[str, Any]:
    """Run one hold drop (module docstring); the result dict."""
    cfg = RigConfig(
        sitl_dir=sitl_dir,
        rootfs=work / "rootfs",
        instance=args.instance,
        zenoh_listen=f"tcp/127.0.0.1:{free_tcp_port()}",
        vehicle_mass_kg=args.vehicle_mass_kg,
        payload_kg=args.payload_kg,
        estimator=args.estimator,
        forward_vision=args.estimator == "vision",
        params={"MIS_TAKEOFF_ALT": args.alt_m},
        seed=args.seed,
        events=work / "events.jsonl",
        truth_log=work / "truth.jsonl",
    )
    rig = Px4SihRig(cfg)
    g = rig.ground
    try:
        rig.start()
        _wait(rig.px4_ready, 90.0, "PX4 pre-arm checks")
        if g.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != 0:
            raise RuntimeError("PX4 refused to arm")
        nan = math.nan
        if g.command(MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan) != 0:
            raise RuntimeError("PX4 refused the take-off")
        rig.event("takeoff", alt_m=args.alt_m)

        def holding() -> bool:  # on PX4's own estimate: with gps it is off the truth
            return g.custom_mode == PX4_MODE_HOLD and -g.local_position_z_ned_m > args.alt_m - 0.2

        _wait(holding, 60.0, "Hold at the take-off altitude")
        t_hold = time.monotonic()
        est: list[float] = []
        truth: list[float] = []
        while time.monotonic() - t_hold < args.settle_s:
            time.sleep(0.05)
            s = rig.latest_truth()
            if s is not None and time.monotonic() - t_hold > args.settle_s / 2:
                truth.append(s.z_m)
                est.append(-g.local_position_z_ned_m)
        rig.release()
        time.sleep(args.window_s + 0.3)
        g.command(MAV_CMD_NAV_LAND)
        _wait(lambda: not g.armed, 60.0, "landed and disarmed")
    finally:
        rig.close()
    out: dict[str, Any] = {
        "payload_kg": args.payload_kg,
        "vehicle_mass_kg": args.vehicle_mass_kg,
        "estimator": args.estimator,
        "alt_m": args.alt_m,
        "settle_s": args.settle_s,
        "window_s": args.window_s,
        "seed": args.seed,
        "hold_truth_z_mean_m": statistics.fmean(truth),
        "hold_truth_z_sd_m": statistics.pstdev(truth),
        "hold_px4_estimate_z_sd_m": statistics.pstdev(est),
        "hold_px4_estimate_minus_truth_m": statistics.fmean(est) - statistics.fmean(truth),
        "px4_params": cfg.px4_params(),
    }
    out.update(release_peak(work / "truth.jsonl", work / "events.jsonl", args.window_s))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sitl_dir = start_rig_command(args.verbose)
    if sitl_dir is None:
        return 2
    with tempfile.TemporaryDirectory(prefix="px4-holddrop-") as tmp:
        work = args.work_dir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        result = fly(args, sitl_dir, work)
    text = json.dumps(result, indent=1)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
