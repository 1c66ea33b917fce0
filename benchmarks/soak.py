"""Soak run: the daemon in a long SITL hover with periodic mocap glitches.

Usage::

    .venv/bin/python benchmarks/soak.py [--duration-s 600] [--glitch-every-s 20]
                                        [--glitch-s 0.1] [--flood-rate-hz R]
                                        [--flood-keys drop,status,land] [--json FILE]

Starts ``python -m sitl`` and ``companion run`` in their own processes, takes off to 1 m,
then hovers for ``--duration-s`` while injecting a mocap dropout of ``--glitch-s`` seconds
(below the 0.2 s stale-mocap timeout, so control is kept) every ``--glitch-every-s`` through
the SITL's fault queryable. The daemon's RSS and CPU (% of one core, psutil) are sampled:
"start" is the mean of the first minute after takeoff (a 10 s warm-up excluded), "end" the mean
of the last minute. PASS when the end RSS is within 5 % of the start RSS, the vehicle was still
in offboard and the daemon had no failsafe at the end. Exit status 0 on PASS.

With ``--flood-rate-hz R`` the daemon has a token and :class:`auth_flood.Flood` sends R
bad-token requests per second (round-robin over ``--flood-keys``) from before the takeoff to
the end of the hover; then PASS also needs no missed control sample outside the injected
dropouts. The daemon's ``status`` (signed, read through :func:`mission.client.request`, which
retries a ``rate_limited`` refusal) is read just before each dropout and 0.5 s after it
ends, so the frames the SITL itself withheld (``missed_samples`` across a dropout) are told
apart from those the daemon missed (every other increase). Reported besides: the totals over
the hover, ``max_sample_gap_s`` (the control loop's longest time between stepped batches while
controlling, which includes the dropouts) and the flood's replies by code.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

_REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(_REPO))
sys.path.insert(0, str(_REPO / "tests"))
sys.path.insert(0, str(_REPO / "benchmarks"))

from auth_flood import Flood, flood_payloads  # noqa: E402
from daemon_process import DaemonHandle, running_daemon  # noqa: E402
from sitl_process import running_sitl  # noqa: E402

from mission import client  # noqa: E402


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def _status(d: DaemonHandle) -> dict[str, Any]:
    """The daemon's status, signed with its token; retried past a ``rate_limited`` refusal."""
    return asyncio.run(
        client.request("status", {}, connect=d.connect, timeout_s=10.0, token=d.token)
    )


def _seq_gaps(
    poses: list[tuple[float, dict[str, Any]]], t0_s: float, dropouts_s: list[float], span_s: float
) -> list[dict[str, Any]]:
    """Each gap in the logged poses' ``seq`` after ``t0_s`` (monotonic): when (s after
    ``t0_s``, the receive time of the pose after it), how many frames, the receive-time gap,
    and whether it falls within ``span_s`` after a dropout was injected."""
    gaps = []
    for (_, a), (_, b) in itertools.pairwise(poses):
        n = (int(b["seq"]) - int(a["seq"])) & 0xFFFFFFFF
        if n > 1 and b["t_s"] >= t0_s:
            in_dropout = any(0.0 <= b["t_s"] - t <= span_s for t in dropouts_s)
            gaps.append(
                {
                    "t_s": round(b["t_s"] - t0_s, 3),
                    "missed": n - 1,
                    "rx_gap_s": round(b["t_s"] - a["t_s"], 4),
                    "in_dropout": in_dropout,
                }
            )
    return gaps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--duration-s", type=float, default=600.0, help="hover time, s")
    ap.add_argument("--glitch-every-s", type=float, default=20.0, help="dropout period, s")
    ap.add_argument("--glitch-s", type=float, default=0.1, help="dropout length, s")
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS/CPU sample period, s")
    ap.add_argument(
        "--flood-rate-hz",
        type=float,
        default=0.0,
        help="bad-token requests per second throughout (0: no flood)",
    )
    ap.add_argument("--flood-keys", default="drop,status,land", help="command keys flooded")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    flooding = args.flood_rate_hz > 0.0
    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    plant = tmp / "plant.toml"
    plant.write_text("payload_mass_kg = 0.095\n", encoding="utf-8")
    window_s = min(60.0, max(args.duration_s / 4.0, args.sample_s))
    samples: list[tuple[float, float, float]] = []  # (t, rss MB, cpu %)
    glitches = 0
    dropout_missed: list[int] = []  # missed_samples across each dropout (SITL-withheld)
    dropouts_s: list[float] = []  # monotonic injection times
    token = secrets.token_hex(16).encode() if flooding else None
    flood = None
    with (
        running_sitl(plant=plant) as sitl,
        running_daemon(sitl, tmp / "daemon", token=token) as d,
    ):
        if flooding:
            payloads = flood_payloads("bad_token", args.flood_keys.split(","), "drone1")
            flood = Flood(d.connect, payloads, args.flood_rate_hz)
            flood.start()
        try:
            rc, reply = d.mission("takeoff", "1.0", timeout_s=90)
            if rc != 0:
                print(f"takeoff failed: {reply}", file=sys.stderr)
                return 2
            proc = psutil.Process(d.process.pid)
            proc.cpu_percent(None)
            first = _status(d)
            t0 = time.monotonic()
            next_glitch = t0 + args.glitch_every_s
            next_sample = t0 + min(10.0, args.duration_s / 10.0)  # warm-up
            max_alt_err = 0.0
            while (now := time.monotonic()) < t0 + args.duration_s:
                if args.glitch_every_s > 0 and now >= next_glitch:
                    before = _status(d)["missed_samples"]
                    dropouts_s.append(time.monotonic())
                    d.fault({"fault": "mocap_dropout", "duration_s": args.glitch_s})
                    time.sleep(args.glitch_s + 0.5)
                    dropout_missed.append(_status(d)["missed_samples"] - before)
                    glitches += 1
                    next_glitch += args.glitch_every_s
                if now >= next_sample:
                    samples.append((now - t0, proc.memory_info().rss / 1e6, proc.cpu_percent(None)))
                    state = d.sitl_state()
                    max_alt_err = max(max_alt_err, abs(-state["position_ned_m"][2] - 1.0))
                    next_sample += args.sample_s
                time.sleep(0.05)
            status = _status(d)
        finally:
            if flood is not None:
                flood.stop()
        sitl_mode = d.sitl_state()["flight_mode"]
        exit_s = d.sigterm()
        flight_log = d.log()
        log_ok = not flight_log.truncated
    gaps = _seq_gaps(flight_log["/pose"], t0, dropouts_s, args.glitch_s + 0.5)
    outside = [g for g in gaps if not g["in_dropout"]]
    start = [s for s in samples if s[0] <= samples[0][0] + window_s]
    end = [s for s in samples if s[0] >= samples[-1][0] - window_s]
    rss0, rss1 = _mean([s[1] for s in start]), _mean([s[1] for s in end])
    cpu0, cpu1 = _mean([s[2] for s in start]), _mean([s[2] for s in end])
    growth = (rss1 - rss0) / rss0 * 100.0
    missed = status["missed_samples"] - first["missed_samples"]
    missed_in_dropouts = sum(dropout_missed)
    missed_by_daemon = missed - missed_in_dropouts
    ok = growth <= 5.0 and sitl_mode == "offboard" and status["failsafe"] is None
    if flooding:
        ok = ok and missed_by_daemon == 0
    result: dict[str, Any] = {
        "duration_s": args.duration_s,
        "glitches": glitches,
        "glitch_s": args.glitch_s,
        "rss_start_mb": round(rss0, 2),
        "rss_end_mb": round(rss1, 2),
        "rss_growth_percent": round(growth, 2),
        "cpu_start_percent": round(cpu0, 2),
        "cpu_end_percent": round(cpu1, 2),
        "rss_max_mb": round(max(s[1] for s in samples), 2),
        "max_alt_err_m": round(max_alt_err, 4),
        "failsafe_at_end": status["failsafe"],
        "sitl_mode_at_end": sitl_mode,
        "mocap": status["mocap"],
        "samples_controlled": status["samples"],
        "missed_samples": missed,
        "missed_samples_in_dropouts": missed_in_dropouts,
        "missed_samples_outside_dropouts": missed_by_daemon,
        "missed_per_dropout_min_max": [
            min(dropout_missed, default=0),
            max(dropout_missed, default=0),
        ],
        "caught_up_samples": status["caught_up_samples"] - first["caught_up_samples"],
        "max_sample_gap_s": status.get("max_sample_gap_s"),
        "flood_rate_hz": args.flood_rate_hz,
        "flood_sent": flood.snapshot()[0] if flood is not None else 0,
        "flood_replies": flood.snapshot()[1] if flood is not None else {},
        "sigterm_exit_s": round(exit_s, 3),
        "log_finished": log_ok,
        "log_seq_gaps_outside_dropouts": outside,
        "log_missed_outside_dropouts": sum(g["missed"] for g in outside),
        "log_missed_in_dropouts": sum(g["missed"] for g in gaps if g["in_dropout"]),
        "pass": ok,
    }
    print(json.dumps(result, indent=2))
    print("PASS" if ok else "FAIL")
    if args.json is not None:
        args.json.write_text(json.dumps({**result, "samples": samples}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
