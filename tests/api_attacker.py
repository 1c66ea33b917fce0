"""Test helper, run as its own process: hostile mission-API requests over real zenoh.

``python tests/api_attacker.py CONNECT [--vehicle drone1] [--keys status,land,drop]`` sends
each payload of :func:`hostile_payloads` (deeply nested JSON, oversized, binary, wrong types,
unknown keys, control characters in ``request_id``, forged signatures) to every key and
prints one JSON line ``{"key", "case", "code"}`` per query (``code`` ``null``: no reply), then
``{"done": true}``. The process knows no token, like an attacker on the network.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.wire.session import open_session
from companion.wire.signing import sign_request

#: What the journal-injection case puts in ``request_id``.
INJECTED_LINE = "FAKE companion[1]: mission drop accepted"


def hostile_payloads(cmd: str) -> dict[str, bytes]:
    """Case name → payload for the queryable ``cmd``."""
    forged = sign_request({"v": 1, "cmd": cmd, "vehicle": "drone1"}, secrets.token_hex(16).encode())
    return {
        "nested_array": b"[" * 2000 + b"]" * 2000,  # 4000 B: RecursionError in json.loads
        "nested_object": b'{"a":' * 600 + b"1" + b"}" * 600,
        "nested_in_body": json.dumps(
            {"v": 1, "cmd": cmd, "x": json.loads("[" * 900 + "]" * 900)}
        ).encode(),
        "deep_auth": b'{"v": 1, "cmd": "'
        + cmd.encode()
        + b'", "auth": '
        + b"[" * 500
        + b"]" * 500
        + b"}",
        "huge": b'{"v": 1, "cmd": "' + cmd.encode() + b'", "pad": "' + b"x" * 100_000 + b'"}',
        "binary": secrets.token_bytes(512),
        "not_utf8": b"\xff\xfe\xfd{",
        "big_int": b'{"v": 1, "cmd": "' + cmd.encode() + b'", "mass_kg": ' + b"9" * 4000 + b"}",
        "wrong_types": json.dumps({"v": "1", "cmd": 7, "mass_kg": [1]}).encode(),
        "unknown_keys": json.dumps({"v": 1, "cmd": cmd, "surprise": {"x": 1}}).encode(),
        "array_body": b"[1, 2, 3]",
        "empty": b"",
        "injected_request_id": json.dumps(
            {"v": 1, "cmd": cmd, "request_id": f"x\n{INJECTED_LINE}\r\x1b[2J"}
        ).encode(),
        "bad_token": json.dumps(forged).encode(),
        "bad_auth_block": json.dumps({"v": 1, "cmd": cmd, "auth": {"ts": "soon"}}).encode(),
    }


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("connect")
    parser.add_argument("--vehicle", default="drone1")
    parser.add_argument("--keys", default="status,land,drop,takeoff")
    parser.add_argument("--timeout-s", type=float, default=5.0)
    args = parser.parse_args()
    session = open_session(connect=[args.connect], mode="client")
    try:
        for cmd in args.keys.split(","):
            key = f"companion/{args.vehicle}/{cmd}"
            for case, payload in hostile_payloads(cmd).items():
                code = None
                for reply in session.get(key, payload=payload, timeout=args.timeout_s):
                    if reply.ok is not None:
                        code = json.loads(reply.ok.payload.to_bytes()).get("code")
                        break
                print(json.dumps({"key": key, "case": case, "code": code}), flush=True)
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
    print(json.dumps({"done": True}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
