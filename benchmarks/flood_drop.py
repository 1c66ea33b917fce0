"""Hybrid drops with and without a flood of bad-token mission-API requests: loop health and l2.

Usage::

    .venv/bin/python benchmarks/flood_drop.py [--n 3] [--rate-hz 200] [--keys drop,status,land]
        [--mass-kg 0.095] [--settle-s 5] [--json FILE]

Each drop on a fresh built-in SITL (``python -m sitl``, the payload hooked again) with a fresh
daemon (``companion run`` with a token, the payload assumed attached), in separate processes
on loopback: ``mission takeoff 1.0``, ``--settle-s`` of hover, ``mission drop MASS --dob
hybrid``, ``mission land``, each signed with the vehicle's token. The settling time keeps the
drops comparable: right after the takeoff the l2 still falls with every second of hover, and
the flood delays the drop request (``rate_limited`` refusals, retried by the client) by up to
a second. ``--n`` quiet drops and ``--n`` flooded drops, alternating (quiet first); in a
flooded one :class:`auth_flood.Flood` sends ``--rate-hz`` bad-token requests per second
round-robin over ``--keys`` from before the takeoff until the drop reply. The daemon's CPU
(% of one core, psutil) is measured over that same span.

Prints one row per drop (l2, max dev, the drop window's ``missed_samples`` and
``max_sample_gap_s``, daemon CPU, how long the ``mission drop`` command took, the flood's
requests and replies by code) and the mean of the quiet and the flooded drops. A plain
script: it prints figures and judges nothing.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import psutil

_REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(_REPO / "tests"))
sys.path.insert(0, str(_REPO / "benchmarks"))

from auth_flood import Flood, flood_payloads  # noqa: E402
from daemon_process import running_daemon  # noqa: E402
from sitl_process import running_sitl  # noqa: E402

_PAYLOAD_TOML = "[payload]\nassume_attached_on_start = true\n"


def _cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return float(t.user + t.system)


def fly_drop(work: Path, args: argparse.Namespace, flooded: bool) -> dict[str, Any]:
    """One takeoff / hybrid drop / land on a fresh SITL and daemon; the drop's figures."""
    work.mkdir(parents=True, exist_ok=True)
    plant = work / "plant.toml"
    plant.write_text(f"payload_mass_kg = {args.mass_kg}\n", encoding="utf-8")
    token = secrets.token_hex(16).encode()
    row: dict[str, Any] = {"case": "flood" if flooded else "quiet"}
    with (
        running_sitl(plant=plant, stderr_path=work / "sitl.log") as sitl,
        running_daemon(sitl, work / "daemon", token=token, extra=_PAYLOAD_TOML) as d,
    ):
        proc = psutil.Process(d.process.pid)
        flood = None
        if flooded:
            payloads = flood_payloads("bad_token", args.keys.split(","), "drone1")
            flood = Flood(d.connect, payloads, args.rate_hz)
        cpu0_s, t0 = _cpu_s(proc), time.monotonic()
        if flood is not None:
            flood.start()
        try:
            rc, reply = d.mission("takeoff", "1.0", timeout_s=90)
            if rc == 0:
                time.sleep(args.settle_s)
                t_drop = time.monotonic()
                rc, reply = d.mission("drop", str(args.mass_kg), "--dob", "hybrid", timeout_s=90)
                row["drop_cmd_s"] = time.monotonic() - t_drop
        finally:
            cpu1_s, t1 = _cpu_s(proc), time.monotonic()
            if flood is not None:
                flood.stop()
        d.mission("land", timeout_s=60)
        row["status"] = d.status()
    row.update(
        code=reply.get("code"),
        completed=bool(reply.get("completed")),
        l2_m=reply.get("l2_m"),
        max_dev_m=reply.get("max_dev_m"),
        n_samples=reply.get("n_samples"),
        missed_samples=reply.get("missed_samples"),
        max_sample_gap_s=reply.get("max_sample_gap_s"),
        cpu_percent=100.0 * (cpu1_s - cpu0_s) / (t1 - t0),
        span_s=t1 - t0,
        reply=reply,
    )
    if flood is not None:
        row["sent"], row["replies"] = flood.snapshot()
    return row


def _fmt(value: Any, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _mean(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [float(r[key]) for r in rows if r.get(key) is not None]
    return sum(values) / len(values) if values else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--n", type=int, default=3, help="drops per case")
    ap.add_argument("--rate-hz", type=float, default=200.0, help="flood requests per second")
    ap.add_argument("--keys", default="drop,status,land", help="command keys flooded")
    ap.add_argument("--mass-kg", type=float, default=0.095)
    ap.add_argument("--settle-s", type=float, default=5.0, help="hover before the drop, s")
    ap.add_argument("--json", type=Path, default=None, help="write every row here")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="flood-drop-"))
    rows: list[dict[str, Any]] = []
    for i in range(args.n):
        for flooded in (False, True):
            row = fly_drop(tmp / f"{i}-{'flood' if flooded else 'quiet'}", args, flooded)
            rows.append(row)
            print(
                f"  {row['case']} {i}: {row['code']} l2={row['l2_m']} "
                f"missed={row['missed_samples']} ({row['span_s']:.0f} s)",
                flush=True,
            )
    print(
        f"\nhybrid drop {args.mass_kg} kg, built-in SITL; flood: bad_token at "
        f"{args.rate_hz:g}/s on {args.keys}, takeoff to drop reply; {args.settle_s:g} s "
        "hover before the drop"
    )
    print(
        "| case | code | l2 m | max dev m | missed_samples | max_sample_gap_s | daemon CPU % "
        "| drop command s | flood sent | flood replies |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['case']} | {r['code']} | {_fmt(r['l2_m'], '.4f')} | "
            f"{_fmt(r['max_dev_m'], '.4f')} | {_fmt(r['missed_samples'], 'd')} | "
            f"{_fmt(r['max_sample_gap_s'], '.4f')} | {r['cpu_percent']:.1f} | "
            f"{_fmt(r.get('drop_cmd_s'), '.2f')} | {r.get('sent', '-')} | "
            f"{dict(Counter(r.get('replies', {}))) or '-'} |"
        )
    for case in ("quiet", "flood"):
        sel = [r for r in rows if r["case"] == case and r["completed"]]
        print(
            f"| mean {case} ({len(sel)} completed) | | {_fmt(_mean(sel, 'l2_m'), '.4f')} | "
            f"{_fmt(_mean(sel, 'max_dev_m'), '.4f')} | {_fmt(_mean(sel, 'missed_samples'), '.2f')} "
            f"| {_fmt(_mean(sel, 'max_sample_gap_s'), '.4f')} | "
            f"{_fmt(_mean(sel, 'cpu_percent'), '.1f')} | {_fmt(_mean(sel, 'drop_cmd_s'), '.2f')} "
            "| | |"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2, default=str), encoding="utf-8")
    print(f"work directory: {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
