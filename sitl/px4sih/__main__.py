"""``python -m sitl.px4sih``: PX4 SITL (SIH) as the vehicle, with mocap, payload and faults.

Usage::

    PX4_SITL_DIR=.../build/px4_sitl_default python -m sitl.px4sih \\
        [--instance 0] [--rootfs DIR] [--api-port 14540] [--gcs-port PORT]
        [--zenoh-listen tcp/127.0.0.1:7447] [--subject drone1] [--payload-kg 0.145]
        [--vehicle-mass-kg 1.0] [--estimator vision|gps] [--param NAME=VALUE ...]
        [--mocap-rate-hz 100] [--mocap-noise-m 0.0005] [--mocap-latency-s 0]
        [--release-delay-s 0] [--forward-vision] [--events FILE] [--truth-log FILE] [-v]

The client (the daemon) binds the API port (``udpin://127.0.0.1:<api-port>``) as it does
for the built-in SITL; ``--gcs-port`` forwards PX4's GCS link to a client port too. Once
PX4 runs and its ground truth flows, one line is printed on stdout (flushed)::

    SITL ready autopilot=px4 sysid=1 api=127.0.0.1:14540 gcs=127.0.0.1:- zenoh=tcp/...
    subject=drone1 pid=4242 simulator=px4-sih instance=0 px4_pid=4243

(on one line), the line :func:`sitl.process.wait_for_line` waits for. SIGTERM or SIGINT
stops the rig and PX4 (exit status 0). See :mod:`sitl.px4sih.rig` for what it does.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from companion.wire.session import DEFAULT_SITL_ZENOH_ENDPOINT
from sitl.px4sih.launcher import Px4StartError, start_rig_command
from sitl.px4sih.rig import Px4SihRig, RigConfig

_log = logging.getLogger("sitl.px4sih")


def _param(text: str) -> tuple[str, float | int]:
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.upper(), int(value)
    except ValueError:
        pass
    try:
        return name.upper(), float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from exc


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``python -m sitl.px4sih``."""
    p = argparse.ArgumentParser(prog="python -m sitl.px4sih", description=__doc__.split("\n")[0])
    a = p.add_argument
    a("--instance", type=int, default=0, help="PX4 instance -i (ports 14580+i, 18570+i)")
    a("--rootfs", type=Path, default=None, help="PX4 working dir, emptied (default: a temp dir)")
    a("--api-port", type=int, default=14540, help="UDP port the client binds (API link)")
    a("--gcs-port", type=int, default=None, help="also forward the GCS link to this UDP port")
    a("--zenoh-listen", default=DEFAULT_SITL_ZENOH_ENDPOINT, help="zenoh listen endpoint")
    a("--subject", default="drone1", help="mocap subject: vicon/<subject>/pose")
    a("--vehicle-mass-kg", type=float, default=1.0, help="SIH mass without payload, kg")
    a("--payload-kg", type=float, default=0.0, help="hooked payload, kg (SIH_MASS adds it)")
    a(
        "--estimator",
        choices=("vision", "gps"),
        default="vision",
        help="EKF2 on the forwarded mocap (vision) or SIH's GNSS/baro/mag (gps)",
    )
    a(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="PX4 parameter at start (repeatable)",
    )
    a("--truth-rate-hz", type=float, default=250.0, help="HIL_STATE_QUATERNION rate asked")
    a("--mocap-rate-hz", type=float, default=100.0, help="mocap frames per second")
    a("--mocap-noise-m", type=float, default=0.0005, help="mocap position noise SD, m")
    a("--mocap-latency-s", type=float, default=0.0, help="capture-to-publish delay, s")
    a("--release-delay-s", type=float, default=0.0, help="release command to mass change, s")
    a("--release-servo", type=int, default=9, help="DO_SET_SERVO instance that releases")
    a(
        "--forward-vision",
        action="store_true",
        help="send the mocap poses to PX4 as VISION_POSITION_ESTIMATE (no companion)",
    )
    a("--ulog", action="store_true", help="keep PX4's ULog logger on (SDLOG_MODE default)")
    a("--seed", type=int, default=0, help="mocap noise and fault RNG seed")
    a("--events", type=Path, default=None, help="append JSONL events to FILE")
    a("--truth-log", type=Path, default=None, help="write every truth sample (JSONL) to FILE")
    a("-v", "--verbose", action="count", default=0, help="-v info, -vv debug")
    return p


def _check(args: argparse.Namespace) -> str | None:
    if not 0.0 < args.mocap_rate_hz <= 500.0:
        return "--mocap-rate-hz must be in (0, 500]"
    if args.mocap_noise_m < 0.0 or not 0.0 <= args.mocap_latency_s <= 1.0:
        return "--mocap-noise-m must be ≥ 0 and --mocap-latency-s in [0, 1]"
    if args.vehicle_mass_kg <= 0.0 or args.payload_kg < 0.0 or args.release_delay_s < 0.0:
        return "masses must be positive (payload ≥ 0) and --release-delay-s ≥ 0"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the rig until SIGTERM/SIGINT; return the exit status."""
    args = build_parser().parse_args(argv)
    sitl_dir = start_rig_command(args.verbose)
    if sitl_dir is None:
        return 2
    problem = _check(args)
    if problem:
        _log.error("%s", problem)
        return 2
    tmp = None
    if args.rootfs is None:
        tmp = tempfile.TemporaryDirectory(prefix=f"px4sih-{args.instance}-")
        args.rootfs = Path(tmp.name) / "rootfs"
    cfg = RigConfig(
        sitl_dir=sitl_dir,
        rootfs=args.rootfs,
        instance=args.instance,
        api_port=args.api_port,
        gcs_port=args.gcs_port,
        zenoh_listen=args.zenoh_listen,
        subject=args.subject,
        vehicle_mass_kg=args.vehicle_mass_kg,
        payload_kg=args.payload_kg,
        estimator=args.estimator,
        params=dict(args.param),
        truth_rate_hz=args.truth_rate_hz,
        mocap_rate_hz=args.mocap_rate_hz,
        mocap_noise_m=args.mocap_noise_m,
        mocap_latency_s=args.mocap_latency_s,
        release_delay_s=args.release_delay_s,
        release_servo=args.release_servo,
        forward_vision=args.forward_vision,
        ulog=args.ulog,
        seed=args.seed,
        events=args.events,
        truth_log=args.truth_log,
    )
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        _log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rig = Px4SihRig(cfg)
    try:
        try:
            rig.start()
        except (Px4StartError, RuntimeError, TimeoutError) as exc:
            _log.error("PX4 SIH rig did not start: %s", exc)
            _log.error("PX4 console:\n%s", rig.px4.console_tail())
            return 1
        gcs = "-" if args.gcs_port is None else str(args.gcs_port)
        print(
            f"SITL ready autopilot=px4 sysid={rig.px4.sysid} api=127.0.0.1:{args.api_port} "
            f"gcs=127.0.0.1:{gcs} zenoh={args.zenoh_listen} subject={args.subject} "
            f"pid={os.getpid()} simulator=px4-sih instance={args.instance} px4_pid={rig.px4.pid}",
            flush=True,
        )
        while not stop.wait(0.5):
            if not rig.px4.alive():
                _log.error("PX4 exited; console:\n%s", rig.px4.console_tail())
                return 1
        return 0
    finally:
        rig.close()
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
