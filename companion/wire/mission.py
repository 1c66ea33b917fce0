"""Mission API wire format, version 1: JSON requests and replies over zenoh queries.

Each command is a zenoh queryable ``companion/<vehicle>/<cmd>``, ``cmd`` one of ``takeoff``,
``drop``, ``land``, ``status`` (and ``goto``, ``identify`` and ``abort`` when the daemon offers
them). The query payload is one UTF-8 JSON object of at most :data:`MAX_REQUEST_BYTES`
bytes; the reply payload is one JSON object. Requests::

    {"v": 1, "cmd": "takeoff", "vehicle": "drone1", "alt_m": 1.5, "request_id": "…",
     "auth": {"ts": 1767225600.1, "nonce": "…", "mac": "…"}}
    {"v": 1, "cmd": "drop", "vehicle": "drone1", "mass_kg": 0.095, "dob": "hybrid",
     "method": null, "request_id": "…", "auth": {…}}
    {"v": 1, "cmd": "goto", "x_m": 1.0, "y_m": 0.5, "alt_m": null, "request_id": "…"}
    {"v": 1, "cmd": "identify", "duration_s": 30.0, "amplitude": null, "signal": null}
    {"v": 1, "cmd": "land", "request_id": "…"}
    {"v": 1, "cmd": "abort", "request_id": "…"}
    {"v": 1, "cmd": "status", "request_id": "…"}

``v`` (required) is the protocol version; ``vehicle`` (optional, sent by the mission client)
must name the vehicle that serves the key, so a signed request cannot be redirected to
another vehicle; ``request_id`` (optional, 1–64 characters of ``A–Z a–z 0–9 . _ : -``) is
echoed back in the reply; ``auth`` (optional) is the signature block of
``companion.wire.signing`` (``{"ts", "nonce", "mac"}``, HMAC-SHA256 over the canonical JSON of
the rest of the body), required by a daemon with a token for every command (``status``
included). Unknown fields are refused, and so is a body nested deeper than
:data:`MAX_REQUEST_DEPTH` (the schema's deepest value is ``auth.mac``, depth 2). Units: ``alt_m``
metres above the takeoff point (z up), ``x_m``/``y_m`` metres in the mocap world frame,
``mass_kg`` kilograms. ``dob`` chooses the disturbance observer for this drop (``none``,
``standard``, ``hybrid``; ``null`` or absent: the daemon's ``control.dob``); ``method`` the
learning-filter design (``paper``, ``weighted``, ``lifted``; ``null``: the daemon's default).

Every reply has ``{"v": 1, "cmd": …, "accepted": bool, "completed": bool, "code": str,
"error": str | null, "request_id": …}``. A reply is sent when the command has finished
(takeoff: hovering at the altitude; drop: the 7.7 s window recorded; land: landed; abort:
control handed back), so
``accepted and completed`` means success; ``code`` is ``"ok"`` then and one of
:class:`ReplyCode` otherwise. A refusal moves nothing. The drop reply (:class:`DropReport`)
adds ``mass_kg, dob, method, l2_m, max_dev_m, ss_err_m, log`` (metres, kilograms, the flight
log path) and the loop's health over the window (``n_samples``, ``missed_samples``,
``max_sample_gap_s``), and the status reply (:class:`StatusReply`) the vehicle state.
A daemon with a token adds ``"auth": {"mac": …}`` to the reply of every request whose MAC it
verified: the reply's MAC binds it to that request (``companion.wire.signing.sign_reply``),
and the mission client checks it and the echoed ``request_id``.

``debug_stall`` (``{"v": 1, "cmd": "debug_stall", "duration_s": S}``, 0 < S ≤ 30) is a test
hook served only with ``debug.allow_stall`` and a token, to signed requests.

>>> validate_request("drop", {"v": 1, "cmd": "drop", "mass_kg": 0.095}).dob is None
True
>>> validate_request("drop", {"v": 1, "cmd": "drop", "mass_kg": "0.095"})
Traceback (most recent call last):
...
companion.wire.mission.RequestRefusedError: mass_kg: Input should be a valid number
>>> DropReport.model_validate(refuse(ReplyCode.BUSY, "a drop is in progress")).completed
False
"""

from __future__ import annotations

import json
import math
import re
from enum import StrEnum
from typing import Annotated, Any, Literal, cast

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from companion.errors import DropRefusedError

__all__ = [
    "API_VERSION",
    "COMMANDS",
    "MAX_REQUEST_BYTES",
    "MAX_REQUEST_DEPTH",
    "REPLY_MODELS",
    "REQUEST_ID_PATTERN",
    "REQUEST_MODELS",
    "AbortRequest",
    "ActuationMode",
    "DebugStallRequest",
    "DobSetting",
    "DropReport",
    "DropRequest",
    "GotoRequest",
    "IdentifyReply",
    "IdentifyRequest",
    "LandRequest",
    "Reply",
    "ReplyCode",
    "Request",
    "RequestRefusedError",
    "StatusReply",
    "StatusRequest",
    "TakeoffRequest",
    "aborted",
    "decode_body",
    "refuse",
    "request_id_of",
    "validate_request",
]

#: Protocol version carried in every request and reply as ``v``.
API_VERSION = 1
#: Largest accepted request payload, bytes.
MAX_REQUEST_BYTES = 4096
#: Deepest nesting of arrays and objects a request may have (the body is depth 1).
MAX_REQUEST_DEPTH = 4
#: What a ``request_id`` may contain: printable ASCII without spaces or quotes, so an echoed
#: or logged id can never carry a control character or a line break.
REQUEST_ID_PATTERN = r"^[A-Za-z0-9._:-]{1,64}$"


_REQUEST_ID_RE = re.compile(REQUEST_ID_PATTERN)


class ActuationMode(StrEnum):
    """How the daemon commands altitude: ``thrust`` (attitude and collective thrust
    setpoints, the DOB acts on thrust) or ``position`` (NED position setpoints, the DOB acts on
    the altitude reference)."""

    THRUST = "thrust"
    POSITION = "position"


class DobSetting(StrEnum):
    """The disturbance observer during a drop: none, the standard DOB, or the hybrid DOB
    (standard plus the learning signal d̂_l)."""

    NONE = "none"
    STANDARD = "standard"
    HYBRID = "hybrid"


class ReplyCode(StrEnum):
    """Machine-readable outcome of a request (``code`` in every reply)."""

    OK = "ok"
    # argument checks (server or daemon)
    INVALID_MASS = "invalid_mass"  #: mass_kg not a finite number > 0
    MASS_OVER_CAPACITY = "mass_over_capacity"  #: mass_kg above the vehicle's capacity
    INVALID_ARGUMENT = "invalid_argument"  #: another argument out of range or mistyped
    # vehicle state (daemon)
    NOT_ARMED = "not_armed"
    NOT_OFFBOARD = "not_offboard"
    NOT_HOVERING = "not_hovering"
    NOT_LANDED = "not_landed"
    ALREADY_RELEASED = "already_released"
    #: no payload is known to be attached (fresh or corrupt state, never confirmed)
    PAYLOAD_UNKNOWN = "payload_unknown"
    BUSY = "busy"  #: another command is in progress, or too many requests in flight
    FAILSAFE = "failsafe"  #: a failsafe is active
    #: the autopilot's set-up fails a check the daemon makes before flying (see ``status``)
    PREFLIGHT = "preflight"
    ABORTED = "aborted"  #: accepted, but stopped before completing
    #: the autopilot refused the release or did not acknowledge it in time (payload kept)
    RELEASE_REFUSED = "release_refused"
    #: acknowledged, but the vehicle did not get lighter (the payload may still hang on)
    RELEASE_UNCONFIRMED = "release_unconfirmed"
    #: the vehicle got lighter by a weight other than the requested mass's
    MASS_MISMATCH = "mass_mismatch"
    #: too little free disk for the flight log and the state file (see ``log.min_free_mb``)
    DISK_FULL = "disk_full"
    UNSUPPORTED = "unsupported"  #: the daemon does not offer this command
    #: the measured mocap rate is off the DOB design's 1/Ts beyond the tolerance (or unknown)
    RATE_MISMATCH = "rate_mismatch"
    # request checks (server)
    UNAUTHENTICATED = "unauthenticated"  #: no auth block where one is required
    BAD_TOKEN = "bad_token"  #: signature does not match the vehicle's token
    REPLAYED = "replayed"  #: nonce already seen or timestamp out of the window
    RATE_LIMITED = "rate_limited"  #: more requests on this key than its rate limit allows
    MALFORMED = "malformed"  #: not a JSON object of the schema
    OVERSIZED = "oversized"  #: payload larger than MAX_REQUEST_BYTES
    UNSUPPORTED_VERSION = "unsupported_version"  #: ``v`` is not API_VERSION
    INTERNAL = "internal"  #: the daemon failed while handling the request
    # client side only (the mission package; never sent by the daemon)
    TIMEOUT = "timeout"  #: no reply within the client's timeout
    UNREACHABLE = "unreachable"  #: no daemon at the endpoint / no queryable
    #: a signed request got no reply bound to it (no or a wrong reply MAC, another request_id)
    UNVERIFIED_REPLY = "unverified_reply"


class RequestRefusedError(DropRefusedError):
    """A request failed the server-side checks; ``code`` says which."""

    code: ReplyCode

    def __init__(self, code: ReplyCode, message: str) -> None:
        super().__init__(code, message)


_Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    v: Literal[1] = Field(description="protocol version, must be 1")
    vehicle: str | None = Field(default=None, max_length=64, description="target vehicle")
    request_id: str | None = Field(
        default=None, pattern=REQUEST_ID_PATTERN, description="echoed back"
    )
    auth: dict[str, Any] | None = Field(default=None, description="signature block")


class TakeoffRequest(_Request):
    """Take off and hover at ``alt_m`` metres above the takeoff point (0 < alt_m ≤ 50).

    In the air the daemon takes control only from a mode it commanded itself; with
    ``take_control`` it also takes it from the autopilot's position hold (``HOLD``) that
    someone else chose (a daemon restarted in flight, the hold of an offboard-loss failsafe),
    never from a landing, a return or a pilot's mode."""

    cmd: Literal["takeoff"]
    alt_m: _Finite = Field(gt=0.0, le=50.0)
    take_control: bool = Field(default=False, strict=True)


class DropRequest(_Request):
    """Release the payload of ``mass_kg`` kilograms (0 < mass_kg; capacity: the daemon)."""

    cmd: Literal["drop"]
    mass_kg: _Finite = Field(gt=0.0)
    #: ``None``: the daemon's configured default (``control.dob``).
    dob: DobSetting | None = None
    method: str | None = Field(default=None, max_length=32, pattern=r"^[a-z_]+$")


class GotoRequest(_Request):
    """Fly to ``(x_m, y_m)`` in the mocap world frame, at ``alt_m`` (``None``: keep)."""

    cmd: Literal["goto"]
    x_m: _Finite = Field(ge=-100.0, le=100.0)
    y_m: _Finite = Field(ge=-100.0, le=100.0)
    alt_m: _Finite | None = Field(default=None, gt=0.0, le=50.0)


class IdentifyRequest(_Request):
    """Fly an identification excitation from the hover: ``duration_s`` seconds of ``signal``
    (``prbs`` or ``multisine``) of ``amplitude`` DOB-channel units (thrust deviation or
    metres); ``None``: the daemon's ``[identify]`` defaults."""

    cmd: Literal["identify"]
    duration_s: _Finite | None = Field(default=None, gt=0.0, le=600.0)
    amplitude: _Finite | None = Field(default=None, gt=0.0, le=1.0)
    signal: Literal["prbs", "multisine"] | None = None


class LandRequest(_Request):
    """Land at the current position and disarm."""

    cmd: Literal["land"]


class AbortRequest(_Request):
    """Hand control back now: preempt any running command, stop commanding, and switch the
    autopilot to hold if (and only if) its mode is one the daemon commanded."""

    cmd: Literal["abort"]


class StatusRequest(_Request):
    """Report the vehicle and daemon state; moves nothing."""

    cmd: Literal["status"]


class DebugStallRequest(_Request):
    """Test hook (``debug.allow_stall``): block the control loop for ``duration_s`` seconds."""

    cmd: Literal["debug_stall"]
    duration_s: _Finite = Field(gt=0.0, le=30.0)


Request = (
    TakeoffRequest
    | DropRequest
    | GotoRequest
    | IdentifyRequest
    | LandRequest
    | AbortRequest
    | StatusRequest
    | DebugStallRequest
)

#: cmd -> request model.
REQUEST_MODELS: dict[str, type[_Request]] = {
    "takeoff": TakeoffRequest,
    "drop": DropRequest,
    "goto": GotoRequest,
    "identify": IdentifyRequest,
    "land": LandRequest,
    "abort": AbortRequest,
    "status": StatusRequest,
    "debug_stall": DebugStallRequest,
}
#: The commands every daemon serves (``goto`` and ``identify`` are optional).
COMMANDS: tuple[str, ...] = ("takeoff", "drop", "land", "status")


class Reply(BaseModel):
    """Common reply fields; handlers may add more (kept as extra fields)."""

    model_config = ConfigDict(extra="allow")

    v: int = API_VERSION
    cmd: str | None = None
    accepted: bool
    completed: bool = Field(default=False, description="defaults to accepted")
    code: str = Field(description="a ReplyCode value")
    error: str | None = None
    request_id: str | None = None

    @model_validator(mode="before")
    @classmethod
    def _default_completed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "completed" not in data and "accepted" in data:
            return {**data, "completed": bool(data["accepted"])}
        return data

    @property
    def ok(self) -> bool:
        """The command was accepted and completed."""
        return self.accepted and self.completed


class DropReport(Reply):
    """Reply to ``drop``: the drop metrics over the 7.7 s window (metres)."""

    mass_kg: float | None = None
    dob: str | None = None
    method: str | None = None
    l2_m: float | None = Field(default=None, description="sqrt(sum (z - z_ref)^2), m")
    max_dev_m: float | None = Field(default=None, description="max |z - z_ref|, m")
    ss_err_m: float | None = Field(default=None, description="mean |z - z_ref|, last 1 s, m")
    log: str | None = Field(default=None, description="flight log path on the vehicle")
    n_samples: int | None = Field(default=None, description="control samples in the window")
    missed_samples: int | None = Field(
        default=None, description="mocap frames lost or superseded in the window (seq gaps)"
    )
    max_sample_gap_s: float | None = Field(
        default=None, description="longest time between two control samples in the window, s"
    )
    dob_before: str | None = Field(
        default=None, description="the DOB running when the drop was requested"
    )
    hover_wait_s: float | None = Field(
        default=None, description="time waited for a steady hover before the release, s"
    )
    dob_switch_s: float | None = Field(
        default=None, description="time the DOB switch and the settling took in the hover, s"
    )
    release_check: str | None = Field(
        default=None,
        description="the physics verdict: release_confirmed, release_unconfirmed, mass_mismatch",
    )


class IdentifyReply(Reply):
    """Reply to ``identify``: the flight log holding the excitation (``/excitation`` samples,
    ``identify`` start/end events) and the excitation's figures."""

    log: str | None = Field(default=None, description="flight log path on the vehicle")
    mode: str | None = Field(default=None, description="actuation mode of the excitation")
    signal: str | None = None
    dob: str | None = Field(default=None, description="the DOB that ran during the excitation")
    duration_s: float | None = Field(default=None, description="excitation flown, s")
    amplitude: float | None = Field(default=None, description="±amplitude, DOB-channel units")
    samples: int | None = Field(default=None, description="control samples excited")
    samples_planned: int | None = None
    max_excursion_m: float | None = Field(
        default=None, description="largest |z − z_ref| during the excitation, m"
    )
    excursion_limit_m: float | None = Field(default=None, description="abort bound, m")
    settled: bool | None = Field(
        default=None, description="the vehicle hovered steadily again before the reply"
    )


class StatusReply(Reply):
    """Reply to ``status``. All state fields are optional (``None``: unknown)."""

    armed: bool | None = None
    flight_mode: str | None = None
    landed_state: str | None = None
    alt_m: float | None = Field(default=None, description="altitude, m, z up")
    hovering: bool | None = None
    payload_released: bool | None = None
    failsafe: str | None = None
    log: str | None = None


#: cmd -> reply model.
REPLY_MODELS: dict[str, type[Reply]] = {
    "takeoff": Reply,
    "drop": DropReport,
    "goto": Reply,
    "identify": IdentifyReply,
    "land": Reply,
    "abort": Reply,
    "status": StatusReply,
    "debug_stall": Reply,
}

_ARGUMENT_CODES = {
    "mass_kg": ReplyCode.INVALID_MASS,
    "alt_m": ReplyCode.INVALID_ARGUMENT,
    "x_m": ReplyCode.INVALID_ARGUMENT,
    "y_m": ReplyCode.INVALID_ARGUMENT,
    "dob": ReplyCode.INVALID_ARGUMENT,
    "duration_s": ReplyCode.INVALID_ARGUMENT,
    "method": ReplyCode.INVALID_ARGUMENT,
    "amplitude": ReplyCode.INVALID_ARGUMENT,
    "signal": ReplyCode.INVALID_ARGUMENT,
    "v": ReplyCode.UNSUPPORTED_VERSION,
}


def refuse(
    code: ReplyCode, error: str, *, cmd: str | None = None, request_id: str | None = None
) -> dict[str, Any]:
    """A refusal reply: ``{"v", "cmd", "accepted": false, "completed": false, "code", "error",
    "request_id"}``, ``code`` as its plain string.

    A handler leaves ``cmd`` and ``request_id`` ``None``; the mission API server fills them in.
    A command that was accepted and stopped before completing is :func:`aborted`.

    >>> refuse(ReplyCode.BUSY, "a drop is in progress", cmd="drop")["code"]
    'busy'
    """
    return {
        "v": API_VERSION,
        "cmd": cmd,
        "accepted": False,
        "completed": False,
        "code": str(code),
        "error": error,
        "request_id": request_id,
    }


def aborted(error: str) -> dict[str, Any]:
    """The reply of a command that was accepted and stopped before completing (``aborted``).

    >>> r = aborted("the window is incomplete")
    >>> r["accepted"], r["completed"], r["code"]
    (True, False, 'aborted')
    """
    return {**refuse(ReplyCode.ABORTED, error), "accepted": True}


def decode_body(payload: bytes | None, *, max_bytes: int = MAX_REQUEST_BYTES) -> dict[str, Any]:
    """Check the size of a request payload and parse it as one JSON object.

    ``NaN``/``Infinity`` tokens are accepted here so that a NaN mass is refused as
    ``invalid_mass`` by :func:`validate_request`, not as malformed JSON. Any payload is
    answered by a refusal, never by another exception: binary (not UTF-8), not JSON, nested
    beyond the parser's recursion limit or beyond :data:`MAX_REQUEST_DEPTH`, an integer with
    more digits than Python converts.

    >>> decode_body(b"[" * 2000 + b"]" * 2000)
    Traceback (most recent call last):
    ...
    companion.wire.mission.RequestRefusedError: not UTF-8 JSON: nested too deeply

    :raises RequestRefusedError: ``oversized`` or ``malformed``.
    """
    if payload is None or len(payload) == 0:
        raise RequestRefusedError(ReplyCode.MALFORMED, "empty request")
    if len(payload) > max_bytes:
        raise RequestRefusedError(
            ReplyCode.OVERSIZED, f"request of {len(payload)} B exceeds {max_bytes} B"
        )
    try:
        body = json.loads(payload.decode("utf-8"))
    except RecursionError as exc:
        raise RequestRefusedError(ReplyCode.MALFORMED, "not UTF-8 JSON: nested too deeply") from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise RequestRefusedError(ReplyCode.MALFORMED, f"not UTF-8 JSON: {exc}") from exc
    if not isinstance(body, dict):
        raise RequestRefusedError(ReplyCode.MALFORMED, "request is not a JSON object")
    if _deeper_than(body, MAX_REQUEST_DEPTH):
        raise RequestRefusedError(
            ReplyCode.MALFORMED, f"request nested deeper than {MAX_REQUEST_DEPTH} levels"
        )
    return body


def _deeper_than(value: Any, max_depth: int) -> bool:
    """Whether ``value`` nests lists/dicts deeper than ``max_depth`` (iterative: no recursion)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item
        for child in children:
            if isinstance(child, dict | list):
                if depth + 1 > max_depth:
                    return True
                stack.append((child, depth + 1))
    return False


def request_id_of(body: Any) -> str | None:
    """The body's ``request_id`` if it is one the schema allows (safe to echo and log), else
    ``None``.

    >>> request_id_of({"request_id": "a1"}), request_id_of({"request_id": "a\\nb"})
    ('a1', None)
    """
    rid = body.get("request_id") if isinstance(body, dict) else None
    if isinstance(rid, str) and _REQUEST_ID_RE.fullmatch(rid) is not None:
        return rid
    return None


def validate_request(cmd: str, body: dict[str, Any]) -> Request:
    """Validate a decoded request for the queryable ``cmd``.

    :raises RequestRefusedError: ``unsupported_version`` (``v`` ≠ 1), ``invalid_mass``,
        ``invalid_argument`` or ``malformed`` (wrong ``cmd``, unknown or mistyped fields).
    """
    model = REQUEST_MODELS.get(cmd)
    if model is None:
        raise RequestRefusedError(ReplyCode.UNSUPPORTED, f"unknown command {cmd!r}")
    if body.get("v") != API_VERSION:
        raise RequestRefusedError(
            ReplyCode.UNSUPPORTED_VERSION,
            f"protocol version {body.get('v')!r} not supported (need {API_VERSION})",
        )
    if body.get("cmd") != cmd:
        raise RequestRefusedError(
            ReplyCode.MALFORMED, f"cmd {body.get('cmd')!r} sent to the {cmd!r} queryable"
        )
    try:
        request = model.model_validate(body)
    except ValidationError as exc:
        first = exc.errors(include_url=False, include_input=False)[0]
        field = str(first["loc"][0]) if first["loc"] else ""
        code = _ARGUMENT_CODES.get(field, ReplyCode.MALFORMED)
        if field == "mass_kg" and isinstance(body.get("mass_kg"), float):
            mass = body["mass_kg"]
            if not math.isfinite(mass):
                raise RequestRefusedError(code, "mass_kg: must be finite") from exc
        where = ".".join(str(p) for p in first["loc"]) or "request"
        raise RequestRefusedError(code, f"{where}: {first['msg']}") from exc
    return cast(Request, request)
