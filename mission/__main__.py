"""``python -m mission``: send one mission command to the daemon and print the reply.

::

    python -m mission takeoff 1.5
    python -m mission drop 0.095 --dob hybrid --json
    python -m mission goto 1.0 0.5
    python -m mission identify --duration-s 30 --amplitude 0.03 --json
    python -m mission land
    python -m mission abort
    python -m mission status --json

Common options (after the command): ``--json`` prints the reply object as one JSON line,
``--connect ENDPOINT`` (default ``tcp/127.0.0.1:7448``), ``--vehicle NAME`` (``drone1``),
``--token-file PATH`` (the token is read from the file, never from the command line),
``--timeout S``.

Exit status: 0 the command was accepted and completed; 1 refused or not completed;
3 no reply (timeout, no daemon, no reply bound to this request: ``unverified_reply``) or a
client-side error; 2 usage error (argparse). A daemon with a token answers nothing but a
refusal without ``--token-file``, ``status`` included.

A mass that is not a number (``python -m mission drop heavy``) is sent as a JSON string, so
the daemon refuses it (``invalid_mass``) like any other bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

from companion.wire.mission import ReplyCode, refuse
from mission import client

EXIT_OK = 0
EXIT_REFUSED = 1
EXIT_NO_REPLY = 3


def _number_or_string(text: str) -> float | str:
    """A float when the text parses as one (including ``nan``), else the text unchanged."""
    try:
        return float(text)
    except ValueError:
        return text


def _build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--json", action="store_true", help="print the reply as JSON")
    common.add_argument("--connect", default=client.DEFAULT_CONNECT, help="daemon endpoint")
    common.add_argument("--vehicle", default=client.DEFAULT_VEHICLE, help="vehicle name")
    common.add_argument("--token-file", default=None, help="file holding the vehicle token")
    common.add_argument("--timeout", type=float, default=None, help="reply timeout, s")

    parser = argparse.ArgumentParser(prog="python -m mission", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("takeoff", parents=[common], help="take off and hover")
    p.add_argument("alt_m", type=_number_or_string, metavar="ALT_M", help="altitude, m")
    p.add_argument(
        "--take-control",
        action="store_true",
        help="in the air: also take control from a HOLD the daemon did not command",
    )
    p = sub.add_parser("drop", parents=[common], help="release the payload")
    p.add_argument("mass_kg", type=_number_or_string, metavar="MASS_KG", help="mass, kg")
    p.add_argument(
        "--dob", default=None, help="none | standard | hybrid (default: the daemon's control.dob)"
    )
    p.add_argument("--method", default=None, help="learning-filter method (daemon default)")
    p = sub.add_parser("goto", parents=[common], help="fly to a point (if offered)")
    p.add_argument("x_m", type=_number_or_string, metavar="X_M")
    p.add_argument("y_m", type=_number_or_string, metavar="Y_M")
    p.add_argument("--alt-m", type=_number_or_string, default=None, dest="alt_m")
    p = sub.add_parser("identify", parents=[common], help="fly an identification excitation")
    p.add_argument("--duration-s", type=_number_or_string, default=None, dest="duration_s",
                   help="excitation length, s (default: identify.duration_s)")  # fmt: skip
    p.add_argument("--amplitude", type=_number_or_string, default=None,
                   help="±amplitude: thrust deviation, or m in position mode")  # fmt: skip
    p.add_argument("--signal", default=None, help="prbs | multisine (default: the daemon's)")
    sub.add_parser("land", parents=[common], help="land and disarm (preempts any command)")
    sub.add_parser(
        "abort",
        parents=[common],
        help="hand control back now: stop any command, autopilot holds (if the mode was ours)",
    )
    sub.add_parser("status", parents=[common], help="print the vehicle state")
    return parser


_DEFAULT_TIMEOUT_S = {
    "takeoff": 60.0,
    "goto": 60.0,
    "drop": 30.0,
    "identify": 630.0,
    "land": 60.0,
    "abort": 10.0,
    "status": 5.0,
}


def _args_of(ns: argparse.Namespace) -> dict[str, Any]:
    if ns.cmd == "takeoff":
        return {"alt_m": ns.alt_m, "take_control": True} if ns.take_control else {"alt_m": ns.alt_m}
    if ns.cmd == "drop":
        return {"mass_kg": ns.mass_kg, "dob": ns.dob, "method": ns.method}
    if ns.cmd == "goto":
        return {"x_m": ns.x_m, "y_m": ns.y_m, "alt_m": ns.alt_m}
    if ns.cmd == "identify":
        return {"duration_s": ns.duration_s, "amplitude": ns.amplitude, "signal": ns.signal}
    return {}


def _fmt(value: Any, unit: str) -> str:
    if isinstance(value, int | float) and math.isfinite(value):
        return f"{value:.4f} {unit}"
    return "n/a"


def describe(cmd: str, reply: dict[str, Any]) -> str:
    """One readable line for a reply."""
    if not reply.get("accepted"):
        return f"{cmd} refused ({reply.get('code')}): {reply.get('error')}"
    if cmd == "identify":
        head = (
            "identify done"
            if reply.get("completed", True)
            else f"identify stopped early ({reply.get('code')}): {reply.get('error')}"
        )
        return (
            f"{head}: {reply.get('signal')} ±{reply.get('amplitude')} ({reply.get('mode')} mode, "
            f"DOB {reply.get('dob')}), {reply.get('samples')}/{reply.get('samples_planned')} "
            f"samples, {_fmt(reply.get('duration_s'), 's')}, max excursion "
            f"{_fmt(reply.get('max_excursion_m'), 'm')}; log {reply.get('log')}"
        )
    if not reply.get("completed", True):
        return f"{cmd} accepted but not completed ({reply.get('code')}): {reply.get('error')}"
    if cmd == "drop":
        return (
            f"drop of {reply.get('mass_kg')} kg done (dob {reply.get('dob')}, method "
            f"{reply.get('method')}): l2 {_fmt(reply.get('l2_m'), 'm')}, max dev "
            f"{_fmt(reply.get('max_dev_m'), 'm')}, ss err {_fmt(reply.get('ss_err_m'), 'm')}; "
            f"log {reply.get('log')}"
        )
    if cmd == "status":
        skip = {"v", "cmd", "accepted", "completed", "code", "error", "request_id"}
        state = ", ".join(f"{k}={v}" for k, v in reply.items() if k not in skip)
        return f"status: {state}"
    return f"{cmd} done ({reply.get('code')})"


def main(argv: Sequence[str] | None = None) -> int:
    ns = _build_parser().parse_args(argv)
    timeout_s = ns.timeout if ns.timeout is not None else _DEFAULT_TIMEOUT_S[ns.cmd]
    if ns.cmd == "identify" and ns.timeout is None and isinstance(ns.duration_s, float):
        timeout_s = ns.duration_s + 30.0
    try:
        token = client.read_token_file(ns.token_file) if ns.token_file else None
        reply = asyncio.run(
            client.request(
                ns.cmd,
                _args_of(ns),
                vehicle=ns.vehicle,
                connect=ns.connect,
                timeout_s=timeout_s,
                token=token,
            )
        )
    except (client.MissionError, OSError) as exc:
        code = exc.code if isinstance(exc, client.MissionError) else ReplyCode.INTERNAL
        reply = refuse(code, str(exc), cmd=ns.cmd)
        print(json.dumps(reply) if ns.json else describe(ns.cmd, reply))
        return EXIT_NO_REPLY
    print(json.dumps(reply) if ns.json else describe(ns.cmd, reply))
    if reply.get("accepted") and reply.get("completed", reply.get("accepted")):
        return EXIT_OK
    return EXIT_REFUSED


if __name__ == "__main__":
    sys.exit(main())
