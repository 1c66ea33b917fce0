"""Delivery mission: take off, fly to the drop point, hover, drop the payload, land.

::

    python -m mission.examples.delivery --alt-m 1.5 --x-m 1.0 --y-m 0.5 --mass-kg 0.095

Runs against the daemon's mission API (loopback by default). ``goto`` is optional in the
daemon: when it answers ``unsupported`` the mission says so and drops above the takeoff
point instead. Whatever happens after takeoff, the script asks the vehicle to land. Exit
status 0 when every step completed.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from typing import Any

import mission
from companion.wire.mission import DobSetting, ReplyCode


async def deliver(
    *,
    alt_m: float,
    x_m: float | None,
    y_m: float | None,
    mass_kg: float,
    dob: DobSetting,
    hover_s: float,
    common: dict[str, Any],
) -> bool:
    """Fly the mission; returns True when takeoff, drop and landing all completed."""
    r = await mission.takeoff(alt_m, **common)
    print(f"takeoff to {alt_m} m: {r.code}")
    if not r.ok:
        return False
    ok = True
    try:
        if x_m is not None and y_m is not None:
            g = await mission.goto(x_m, y_m, alt_m, **common)
            if g.code == ReplyCode.UNSUPPORTED:
                print("goto not offered by this daemon: dropping above the takeoff point")
            elif not g.ok:
                print(f"goto refused ({g.code}): {g.error}; dropping where we are")
            else:
                print(f"at ({x_m}, {y_m}) m")
        print(f"hovering {hover_s} s")
        await asyncio.sleep(hover_s)
        report = await mission.drop(mass_kg, dob=dob, **common)
        if report.ok:
            print(
                f"dropped {report.mass_kg} kg (dob {report.dob}): l2 {report.l2_m} m, "
                f"max dev {report.max_dev_m} m, ss err {report.ss_err_m} m; log {report.log}"
            )
        else:
            ok = False
            print(f"drop refused ({report.code}): {report.error}")
    finally:
        landed = await mission.land(**common)
        print(f"land: {landed.code}")
    return ok and landed.ok


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mission.examples.delivery")
    parser.add_argument("--alt-m", type=float, default=1.5, help="hover altitude, m")
    parser.add_argument("--x-m", type=float, default=None, help="drop point x, m (mocap)")
    parser.add_argument("--y-m", type=float, default=None, help="drop point y, m (mocap)")
    parser.add_argument("--mass-kg", type=float, default=0.095, help="payload mass, kg")
    parser.add_argument("--dob", default="hybrid", choices=["none", "standard", "hybrid"])
    parser.add_argument("--hover-s", type=float, default=3.0, help="hover before the drop, s")
    parser.add_argument("--connect", default=mission.DEFAULT_CONNECT)
    parser.add_argument("--vehicle", default=mission.DEFAULT_VEHICLE)
    parser.add_argument("--token-file", default=None)
    args = parser.parse_args(argv)
    common: dict[str, Any] = {"connect": args.connect, "vehicle": args.vehicle}
    if args.token_file:
        common["token"] = mission.read_token_file(args.token_file)
    try:
        ok = asyncio.run(
            deliver(
                alt_m=args.alt_m,
                x_m=args.x_m,
                y_m=args.y_m,
                mass_kg=args.mass_kg,
                dob=DobSetting(args.dob),
                hover_s=args.hover_s,
                common=common,
            )
        )
    except mission.MissionError as exc:
        print(f"mission failed ({exc.code}): {exc}")
        return 3
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
