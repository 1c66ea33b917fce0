"""``python -m sitl``: the built-in SITL in real time, speaking MAVLink on UDP and poses on zenoh.

Usage::

    python -m sitl [--plant FILE|PRESET] [--autopilot px4|ardupilot] [--api-port 14540]
                   [--gcs-port 14550] [--zenoh-listen tcp/127.0.0.1:7447] [--subject drone1]
                   [--events FILE] [--sysid 1] [--hover-thrust-estimator] [--seed N]
                   [--param NAME=VALUE ...] [-v]

``--param`` (repeatable) sets an autopilot parameter before the link comes up, e.g.
``--param EKF2_EV_CTRL=0`` to test the daemon's preflight check against a badly set autopilot.
Unknown names and values that are not numbers are errors (exit status 2).

When everything is up it prints exactly one line on stdout (flushed), e.g.::

    SITL ready autopilot=px4 sysid=1 api=127.0.0.1:14540 gcs=127.0.0.1:14550
    zenoh=tcp/127.0.0.1:7447 subject=drone1 pid=4242

(on one line). Logs go to stderr. SIGTERM or SIGINT stops it cleanly (exit status 0).

zenoh queryables (request and reply JSON):

- ``sitl/<subject>/fault``: inject a fault, see :mod:`sitl.faults` for the schema, e.g.
  ``{"fault": "mocap_dropout", "duration_s": 1.0}``.
- ``sitl/<subject>/state``: the truth ``VehicleState`` as a JSON object (no payload needed),
  plus ``"sim_time_s"`` and ``"active_faults"``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from companion.wire.session import DEFAULT_SITL_ZENOH_ENDPOINT, open_session
from sitl.config import load_plant_config
from sitl.faults import FaultInjector, dump_reply
from sitl.mavlink_endpoint import MavlinkEndpoint
from sitl.mavlink_messages import HOME_ALT_M
from sitl.mocap_publisher import MocapPublisher
from sitl.params import apply_assignments
from sitl.realtime import EventLog, RealtimeRunner, state_to_json
from sitl.vehicle import SimVehicle

_log = logging.getLogger("sitl")


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``python -m sitl``."""
    p = argparse.ArgumentParser(prog="python -m sitl", description=__doc__.split("\n", 1)[0])
    p.add_argument("--plant", type=Path, default=None,
                   help="plant config TOML or a preset in sitl/presets "
                   "(px4-sih-quadx, px4-sih-quadx-vision; default: built-in)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--api-port", type=int, default=14540, help="UDP port of the API client")
    p.add_argument("--gcs-port", type=int, default=14550, help="UDP port of the GCS client")
    p.add_argument("--zenoh-listen", default=DEFAULT_SITL_ZENOH_ENDPOINT,
                   help="zenoh listen endpoint")
    p.add_argument("--subject", default="drone1", help="mocap subject: vicon/<subject>/pose")
    p.add_argument("--events", type=Path, default=None, help="append JSONL events to FILE")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (1..255)")
    p.add_argument("--hover-thrust-estimator", action="store_true",
                   help="enable the autopilot's hover-thrust estimator")
    p.add_argument("--seed", type=int, default=None, help="fault RNG seed (default: plant seed)")
    p.add_argument("--tick-ms", type=float, default=4.0, help="real-time loop period, ms")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set an autopilot parameter at start (repeatable)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    return p


class _Services:
    """The zenoh queryables ``sitl/<subject>/fault`` and ``sitl/<subject>/state``."""

    def __init__(self, *, session: zenoh.Session, subject: str, runner: RealtimeRunner,
                 faults: FaultInjector, events: EventLog) -> None:
        self._runner = runner
        self._faults = faults
        self._events = events
        self.fault_key = f"sitl/{subject}/fault"
        self.state_key = f"sitl/{subject}/state"
        self._queryables = [
            session.declare_queryable(self.fault_key, self._on_fault),
            session.declare_queryable(self.state_key, self._on_state),
        ]

    def _on_fault(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else None
            reply = self._faults.apply_json(payload, now_s=time.monotonic())
            self._events.write("fault", {"kind": "fault_request",
                                         "request": _safe_json(payload), "reply": reply})
            query.reply(self.fault_key, dump_reply(reply))
        except Exception:
            _log.exception("fault query failed")

    def _on_state(self, query: zenoh.Query) -> None:
        try:
            with self._runner.lock:
                state = state_to_json(self._runner.vehicle.state())
                state["sim_time_s"] = self._runner.sim_time_s
            state["active_faults"] = self._faults.active(now_s=time.monotonic())
            query.reply(self.state_key, json.dumps(state, separators=(",", ":")))
        except Exception:
            _log.exception("state query failed")

    def close(self) -> None:
        for queryable in self._queryables:
            queryable.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub


def _safe_json(payload: bytes | None) -> Any:
    if payload is None:
        return None
    try:
        return json.loads(payload)
    except ValueError:
        return payload[:200].decode("utf-8", errors="replace")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the SITL until SIGTERM/SIGINT; return the exit status."""
    args = build_parser().parse_args(argv)
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not 1 <= args.sysid <= 255:
        _log.error("--sysid must be 1..255")
        return 2
    try:
        plant = load_plant_config(args.plant)
    except Exception as exc:
        _log.error("%s", exc)
        return 2
    vehicle = SimVehicle(plant, autopilot=args.autopilot, system_id=args.sysid,
                         hover_thrust_estimator=args.hover_thrust_estimator,
                         home_alt_amsl_m=HOME_ALT_M)
    param_errors = apply_assignments(vehicle.params, args.param)
    for error in param_errors:
        _log.error("--param %s", error)
    if param_errors:
        return 2
    faults = FaultInjector(seed=plant.seed if args.seed is None else args.seed)
    if args.tick_ms <= 0.0 or args.tick_ms > 50.0:
        _log.error("--tick-ms must be in (0, 50]")
        return 2
    try:
        events = EventLog(args.events)
    except OSError as exc:
        _log.error("cannot open the events file: %s", exc)
        return 2
    try:
        session = open_session(listen=[args.zenoh_listen])
    except Exception as exc:
        _log.error("cannot open zenoh session listening on %s: %s", args.zenoh_listen, exc)
        events.close()
        return 2
    endpoint = MavlinkEndpoint(
        vehicle=vehicle, autopilot=args.autopilot, sysid=args.sysid, api_port=args.api_port,
        gcs_port=args.gcs_port, faults=faults,
        emit=lambda event: events.write("endpoint", event),
    )
    mocap = MocapPublisher(session=session, subject=args.subject, faults=faults)
    runner = RealtimeRunner(vehicle=vehicle, endpoint=endpoint, mocap=mocap, events=events,
                            physics_dt_s=1.0 / plant.physics_rate_hz, tick_s=args.tick_ms / 1000.0)
    services = _Services(session=session, subject=args.subject, runner=runner, faults=faults,
                         events=events)

    def _stop(signum: int, _frame: FrameType | None) -> None:
        _log.info("signal %d: stopping", signum)
        runner.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    events.write("sitl", {"kind": "start", "autopilot": args.autopilot, "sysid": args.sysid,
                          "api_port": args.api_port, "gcs_port": args.gcs_port,
                          "zenoh": args.zenoh_listen, "subject": args.subject})
    print(
        f"SITL ready autopilot={args.autopilot} sysid={args.sysid} "
        f"api=127.0.0.1:{args.api_port} gcs=127.0.0.1:{args.gcs_port} "
        f"zenoh={args.zenoh_listen} subject={args.subject} pid={os.getpid()}",
        flush=True,
    )
    try:
        runner.run()
    finally:
        events.write("sitl", {"kind": "stop", "ticks": runner.ticks,
                              "overruns": runner.overruns,
                              "mocap_published": mocap.published,
                              "links": {k: vars(v) for k, v in endpoint.link_stats().items()}})
        services.close()
        mocap.close()
        endpoint.close()
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
        events.close()
    return 0




if __name__ == "__main__":
    sys.exit(main())
