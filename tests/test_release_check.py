"""The release's verdict on the in-process plant (``fly_drop``: the SITL stepped in this
process, the daemon's law and the same :class:`ReleaseSupervisor` as the daemon's drop): a
refused release plays no d̂_l and leaves the payload attached; a payload of another mass reads
``mass_mismatch``; a payload that does not fall reads ``release_unconfirmed``."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import CompanionConfig, ReleaseCheckConfig
from companion.control.law import DropWindow
from companion.flight.release_check import (
    PayloadAfter,
    ReleaseOutcome,
    expected_estimate,
    judge_release,
)
from companion.flight.sim_drop import DropFlight, DropFlightConfig, fly_drop
from companion.wire.mission import ActuationMode
from sitl import mav

#: A learning signal that would be plainly visible (0.02 normalised thrust for 7.7 s).
D_L = np.full(770, 0.02)


def _fly(**kw: object) -> DropFlight:
    return fly_drop(DropFlightConfig(mass_kg=0.095, settle_s=6.0, **kw))  # type: ignore[arg-type]


def _d_hat_l_after_release(f: DropFlight) -> np.ndarray:
    return np.array([m["d_hat_l"] for m in f.messages["/dob"] if m["t_s"] >= f.t_drop_s])


def test_accepted_hybrid_release_plays_the_learning_signal() -> None:
    """The reference for the refused case: an accepted, confirmed release plays d̂_l."""
    f = _fly(dob="hybrid", d_l=D_L)
    sup = f.supervisor
    assert sup is not None
    assert sup.accepted
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.CONFIRMED
    assert sup.learning_stopped is None
    assert sup.payload_after is PayloadAfter.RELEASED
    assert np.count_nonzero(_d_hat_l_after_release(f)) >= 700


def test_refused_release_plays_no_learning_signal_and_keeps_the_payload() -> None:
    """PD_GRIPPER_TYPE = −1 (no gripper): PX4 answers DO_GRIPPER UNSUPPORTED at once. d̂_l
    never plays (not one sample), nothing falls, the payload stays attached."""
    f = _fly(dob="hybrid", d_l=D_L, params={"PD_GRIPPER_TYPE": -1})
    sup = f.supervisor
    assert sup is not None
    assert sup.ack_result == mav.MAV_RESULT_UNSUPPORTED
    assert sup.refused
    assert sup.learning_stopped == f"release ack {mav.MAV_RESULT_UNSUPPORTED}"
    assert not np.any(_d_hat_l_after_release(f))
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.UNCONFIRMED
    assert sup.payload_after is PayloadAfter.ATTACHED
    assert f.report["release_check"] == "release_unconfirmed"


def test_unacknowledged_release_stops_the_learning_signal_at_the_ack_timeout() -> None:
    """No ack within ``payload.release.ack_timeout_s`` (PD_GRIPPER_TO = 10 s > 3 s): d̂_l
    stops at the timeout; the weight did leave, so the state is ``release_pending``."""
    f = _fly(dob="hybrid", d_l=D_L, params={"PD_GRIPPER_TO": 10.0})
    sup = f.supervisor
    assert sup is not None
    assert sup.ack_result == "timeout"
    assert sup.learning_stopped == "release ack timeout"
    t = np.array([m["t_s"] for m in f.messages["/dob"]]) - f.t_drop_s
    d_l = np.array([m["d_hat_l"] for m in f.messages["/dob"]])
    timeout_s = CompanionConfig().payload.release.ack_timeout_s
    assert np.all(d_l[(t >= 0.0) & (t < timeout_s - 0.02)] != 0.0)
    assert not np.any(d_l[t > timeout_s + 0.02])
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.CONFIRMED
    assert sup.payload_after is PayloadAfter.RELEASE_PENDING


@pytest.mark.parametrize(
    ("dob", "mode"),
    [
        ("standard", ActuationMode.THRUST),
        ("none", ActuationMode.THRUST),
        ("hybrid", ActuationMode.THRUST),
        ("standard", ActuationMode.POSITION),
        ("none", ActuationMode.POSITION),
    ],
)
def test_heavier_payload_than_requested_is_a_mass_mismatch(dob: str, mode: ActuationMode) -> None:
    """The plant carries 0.145 kg, the request says 0.095 kg."""
    kw: dict[str, object] = {"dob": dob, "plant_payload_kg": 0.145, "mode": mode}
    if dob == "hybrid":
        kw["d_l"] = np.zeros(770)
    f = _fly(**kw)
    sup = f.supervisor
    assert sup is not None
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.MASS_MISMATCH, sup.check
    assert sup.check.estimated_mass_kg > 0.12
    assert sup.payload_after is PayloadAfter.RELEASED


def test_payload_that_does_not_fall_is_unconfirmed_and_stops_the_signal() -> None:
    """Nothing hooked (the ack is accepted all the same, as PX4's): ``release_unconfirmed``,
    d̂_l cut at the check (1 s), the state stays ``release_pending``."""
    f = _fly(dob="hybrid", d_l=D_L, plant_payload_kg=0.0)
    sup = f.supervisor
    assert sup is not None
    assert sup.accepted
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.UNCONFIRMED
    assert sup.learning_stopped == "release_unconfirmed"
    t = np.array([m["t_s"] for m in f.messages["/dob"]]) - f.t_drop_s
    d_l = np.array([m["d_hat_l"] for m in f.messages["/dob"]])
    assert not np.any(d_l[t > 1.05])
    assert sup.payload_after is PayloadAfter.RELEASE_PENDING


def test_position_mode_verdict_is_only_reported() -> None:
    """Position mode, nothing hooked: the verdict (``release_unconfirmed``) is reported, but by
    default (``position_mode_acts`` off: through PX4's EKF2 the first second is no reliable
    weight) it neither cuts d̂_l nor sets the payload state; the accepted ack decides."""
    f = _fly(dob="hybrid", d_l=D_L, plant_payload_kg=0.0, mode=ActuationMode.POSITION)
    sup = f.supervisor
    assert sup is not None
    assert not sup.physics_acts
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.UNCONFIRMED, sup.check
    assert sup.learning_stopped is None
    t = np.array([m["t_s"] for m in f.messages["/dob"]]) - f.t_drop_s
    d_l = np.array([m["d_hat_l"] for m in f.messages["/dob"]])
    assert np.any(d_l[t > 1.05])
    assert sup.payload_after is PayloadAfter.RELEASED
    assert sup.to_json()["physics_acts"] is False


@pytest.mark.parametrize(
    ("kw", "seed"),
    [
        ({"dob": "standard"}, 0),
        ({"dob": "standard"}, 7),
        ({"dob": "none"}, 0),
        ({"dob": "standard", "mode": ActuationMode.POSITION}, 0),
        ({"dob": "none", "mode": ActuationMode.POSITION}, 0),
        ({"dob": "none", "mode": ActuationMode.POSITION, "mass_kg": 0.05}, 0),
        ({"dob": "standard", "mass_kg": 0.05}, 0),
        ({"dob": "standard", "mass_kg": 0.19}, 0),
    ],
)
def test_matching_payload_is_confirmed(kw: dict[str, object], seed: int) -> None:
    f = fly_drop(DropFlightConfig(**{"mass_kg": 0.095, "settle_s": 6.0, "seed": seed, **kw}))  # type: ignore[arg-type]
    sup = f.supervisor
    assert sup is not None
    assert sup.check is not None
    assert sup.check.outcome is ReleaseOutcome.CONFIRMED, sup.check
    assert sup.payload_after is PayloadAfter.RELEASED


def _window(t: np.ndarray, d: np.ndarray) -> DropWindow:
    return DropWindow(t_s=t, z_m=np.zeros_like(t), z_ref_m=np.zeros_like(t), d_hat_o=d)


def test_judge_release_thresholds() -> None:
    """Synthetic windows: the thresholds of ``ReleaseCheckConfig`` decide."""
    check = ReleaseCheckConfig()
    t = np.arange(0, 121) * 0.01 - 0.01 + 100.0
    kw = {
        "mode": ActuationMode.THRUST,
        "mass_kg": 0.1,
        "vehicle_mass_kg": 1.4,
        "hover_command": 0.5,
        "check": check,
    }
    step = float(
        expected_estimate(
            ActuationMode.THRUST,
            0.1,
            np.zeros(1),
            **{k: kw[k] for k in ("vehicle_mass_kg", "hover_command", "check")},
        )[0]
    )
    assert step == pytest.approx(0.1 / 1.5 * (0.7 * 0.5 + 0.3 * 0.25) / (0.7 + 0.3))
    for factor, outcome in [
        (1.0, ReleaseOutcome.CONFIRMED),
        (1.2, ReleaseOutcome.CONFIRMED),
        (1.3, ReleaseOutcome.MASS_MISMATCH),
        (0.6, ReleaseOutcome.MASS_MISMATCH),
        (0.3, ReleaseOutcome.UNCONFIRMED),
        (-1.0, ReleaseOutcome.UNCONFIRMED),
    ]:
        d = np.where(t > 100.0, factor * step, 0.0)
        v = judge_release(_window(t, d), 100.0, **kw)  # type: ignore[arg-type]
        assert v is not None
        assert v.outcome is outcome, (factor, v)
    # not judged before delay_s of samples
    assert judge_release(_window(t[:50], np.zeros(50)), 100.0, **kw) is None  # type: ignore[arg-type]
