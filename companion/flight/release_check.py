"""Did the payload go? The release's verdict from the autopilot's ack and from the physics.

An accepted ack proves little: PX4 acks DO_GRIPPER after PD_GRIPPER_TO even with no gripper
mapped to an output. What proves a release is the vehicle getting lighter, and the DOB sees
exactly that: its estimate d̂_o = M{z} − Q{u} steps by the payload's weight, expressed in the
DOB's units (d̂_o is the observer's own estimate, without the learning signal d̂_l, so it
measures the real disturbance in every DOB setting; with the DOB off the law runs the observer
from the release without acting, :meth:`ControlLaw.begin_drop`).

Expected estimate for a payload of ``m`` kg on a vehicle of ``M`` kg with it (``M`` =
``control.vehicle_mass_kg`` + ``m``), weight step ``Δa = m·g/M`` (m/s² at the same thrust):

* ``thrust`` mode (normalised collective thrust): the hover command ``u`` must fall by
  ``Δu = (m/M)·f(u)/f'(u)`` with the thrust curve ``f(u) = (1 − k)·u + k·u²``
  (``release_check.thrust_curve_k``; linear ``k = 0`` gives ``(m/M)·u``, i.e. ``m·g`` over the
  thrust per unit command ``M·g/u``). d̂_o settles at ``Δu`` within Q's rise (≈ 0.5 s for the
  built-in 2 Hz third-order Q).
* ``position`` mode (altitude setpoint, m): the estimate depends on how the autopilot's loop
  answers the weight step, and on how far the DOB's P̂ is from that loop. So the expected
  estimate is simulated: a linear model of the autopilot's altitude cascade (P on position
  ``z_p``, PI on velocity ``z_vel_p``, ``z_vel_i``; PX4's defaults) driven by the step ``Δa``,
  observed by the law's own M and Q, with the DOB's command fed back when the DOB is on (the
  learning signal left out). With a P̂ equal to that loop this is the input-equivalent
  setpoint disturbance ``Δa/(z_p·(z_vel_p + z_vel_i/s))``: a jump of ``Δa/(z_p·z_vel_p)``
  that the autopilot's integrator decays with the rate ``z_vel_i/z_vel_p``.

:func:`judge_release` compares the mean of ``d̂_o − d̂_o(release)`` over the last
``average_s`` of the first ``delay_s`` after the command with the mean of the expected
estimate over the same samples (``ratio``), see :class:`~companion.config.ReleaseCheckConfig`.

:class:`ReleaseSupervisor` applies the rules of one release (the daemon's drop and the
in-process flights alike): d̂_l stops at once on a refused ack (NACK), on no ack within
``payload.release.ack_timeout_s`` and on a ``release_unconfirmed`` check; the payload state
afterwards (:attr:`ReleaseSupervisor.payload_after`; in position mode the verdict is only
reported unless ``payload.release_check.position_mode_acts``, and the ack alone decides:
accepted → released, else release_pending):

===================  =====================  ===================  ===================
ack                  confirmed              mass_mismatch        unconfirmed
===================  =====================  ===================  ===================
accepted             released               released             release_pending
refused / timed out  release_pending        release_pending      attached
===================  =====================  ===================  ===================

``release_pending`` ("it may have gone") refuses drops until the operator sets the payload
state; a refused release the physics agrees with leaves the payload ``attached``. Without a
check (control lost before ``delay_s``): accepted → ``release_pending``, refused → attached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig, ReleaseCheckConfig
from companion.control.design import G_M_S2, DobDesign
from companion.control.law import ControlLaw, DropWindow
from companion.control.lti import DiscreteTF
from companion.wire.mission import ActuationMode

__all__ = [
    "PayloadAfter",
    "ReleaseCheck",
    "ReleaseOutcome",
    "ReleaseSupervisor",
    "expected_estimate",
    "judge_release",
]

#: MAV_RESULT_ACCEPTED.
_ACCEPTED = 0


class ReleaseOutcome(StrEnum):
    """What the physics says (``release_check`` in the drop reply and the log)."""

    CONFIRMED = "release_confirmed"
    UNCONFIRMED = "release_unconfirmed"
    MASS_MISMATCH = "mass_mismatch"


class PayloadAfter(StrEnum):
    """The payload state to persist once the release's verdict is in."""

    RELEASED = "released"
    RELEASE_PENDING = "release_pending"
    ATTACHED = "attached"


@dataclass(frozen=True, slots=True)
class ReleaseCheck:
    """The physics check of one release. ``measured`` / ``expected``: mean estimate step over
    the judged samples, DOB-channel units; ``ratio`` = measured/expected;
    ``estimated_mass_kg`` = ratio × the requested mass; ``n_samples`` judged."""

    outcome: ReleaseOutcome
    measured: float
    expected: float
    ratio: float
    estimated_mass_kg: float
    n_samples: int

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome.value,
            "measured": self.measured,
            "expected": self.expected,
            "ratio": self.ratio,
            "estimated_mass_kg": self.estimated_mass_kg,
            "n_samples": self.n_samples,
        }


#: Integration sub-steps of the autopilot-loop model per control sample.
_SUBSTEPS = 10


def _position_response(
    accel_m_s2: float,
    t_s: NDArray[np.float64],
    *,
    design: DobDesign,
    dob_on: bool,
    check: ReleaseCheckConfig,
) -> NDArray[np.float64]:
    """d̂_o at the sample times ``t_s`` (s from the release) for a weight step of
    ``accel_m_s2`` on the autopilot-loop model (see the module docstring); deviations from the
    hover, zero before the step."""
    dt = design.dt_s
    m = DiscreteTF.from_z_inverse(list(design.m.num), list(design.m.den), dt)
    q = DiscreteTF.from_z_inverse(list(design.q.num), list(design.q.den), dt)
    n = int(np.max(np.round(t_s / dt))) + 1 if t_s.size else 0
    h = dt / _SUBSTEPS
    kp, kv, ki = check.z_p, check.z_vel_p, check.z_vel_i
    z = v = integ = u = 0.0
    out = np.zeros(max(n, 1))
    for k in range(n):
        d_o = m.step(z) - q.output()
        out[k] = d_o
        u = -d_o if dob_on else 0.0  # the altitude setpoint deviation the law sends
        q.update(u)
        for _ in range(_SUBSTEPS):  # the autopilot's cascade, the setpoint held
            ev = kp * (u - z) - v
            integ += ki * ev * h
            v += (kv * ev + integ + accel_m_s2) * h
            z += v * h
    idx = np.clip(np.round(t_s / dt).astype(int), 0, out.size - 1)
    return np.asarray(np.where(t_s >= 0.0, out[idx], 0.0), dtype=float)


def expected_estimate(
    mode: ActuationMode,
    mass_kg: float,
    t_s: NDArray[np.float64],
    *,
    vehicle_mass_kg: float,
    hover_command: float,
    check: ReleaseCheckConfig,
    design: DobDesign | None = None,
    dob_on: bool = True,
) -> NDArray[np.float64]:
    """The estimate step (DOB-channel units) expected ``t_s`` seconds after the release of
    ``mass_kg`` (see the module docstring). ``hover_command``: the normalised thrust command
    at the release (thrust mode); ``design``: the law's DOB design and ``dob_on``: the DOB
    acts (position mode)."""
    total_kg = vehicle_mass_kg + mass_kg
    t = np.asarray(t_s, dtype=float)
    if mode == "thrust":
        k, u = check.thrust_curve_k, hover_command
        slope = (1.0 - k) + 2.0 * k * u
        value = (mass_kg / total_kg) * ((1.0 - k) * u + k * u * u) / slope
        return np.full(t.shape, value)
    if design is None:
        raise ValueError("the position-mode estimate needs the DOB design")
    accel = mass_kg * G_M_S2 / total_kg
    return _position_response(accel, t, design=design, dob_on=dob_on, check=check)


def judge_release(
    window: DropWindow,
    t0_s: float,
    *,
    mode: ActuationMode,
    mass_kg: float,
    vehicle_mass_kg: float,
    hover_command: float,
    check: ReleaseCheckConfig,
    design: DobDesign | None = None,
    dob_on: bool = True,
) -> ReleaseCheck | None:
    """The verdict from the drop window (its first sample is the last one before the release
    at ``t0_s``), or ``None`` while it does not yet reach ``t0_s + delay_s``. ``design``,
    ``dob_on``: see :func:`expected_estimate`."""
    t = window.t_s - t0_s
    if t.size < 2 or t[-1] < check.delay_s - 1e-6:
        return None
    sel = (t > check.delay_s - check.average_s - 1e-9) & (t <= check.delay_s + 1e-6)
    if not np.any(sel):
        return None
    step = window.d_hat_o[sel] - window.d_hat_o[0]
    expected = expected_estimate(
        mode,
        mass_kg,
        t[sel],
        vehicle_mass_kg=vehicle_mass_kg,
        hover_command=hover_command,
        check=check,
        design=design,
        dob_on=dob_on,
    )
    measured = float(np.mean(step))
    exp_mean = float(np.mean(expected))
    ratio = measured / exp_mean if exp_mean > 0.0 else math.inf
    if not math.isfinite(ratio) or ratio < check.min_ratio:
        outcome = ReleaseOutcome.UNCONFIRMED
    elif abs(ratio - 1.0) > check.mass_tolerance:
        outcome = ReleaseOutcome.MASS_MISMATCH
    else:
        outcome = ReleaseOutcome.CONFIRMED
    return ReleaseCheck(
        outcome=outcome,
        measured=measured,
        expected=exp_mean,
        ratio=ratio,
        estimated_mass_kg=ratio * mass_kg if math.isfinite(ratio) else math.nan,
        n_samples=int(np.count_nonzero(sel)),
    )


class ReleaseSupervisor:
    """One release, from the sample its command was sent in (``t0_s``, the law's drop
    already begun) to its verdict. Call :meth:`on_ack` with the final MAV_RESULT (``None``:
    no ack within the timeout) and :meth:`poll` after control samples; both stop d̂_l at
    once when the release turns out refused or unconfirmed."""

    def __init__(
        self, *, law: ControlLaw, config: CompanionConfig, mass_kg: float, t0_s: float
    ) -> None:
        self.law = law
        self.mass_kg = float(mass_kg)
        self.t0_s = float(t0_s)
        self._check_cfg = config.payload.release_check
        self._vehicle_mass_kg = config.control.vehicle_mass_kg
        self._hover_command = law.drop_command_u
        self._dob_on = law.dob_mode != "none"  # the setting the drop began with
        #: Whether the physics verdict acts (else it is only reported; see
        #: ``payload.release_check.position_mode_acts``).
        self.physics_acts = law.mode == "thrust" or self._check_cfg.position_mode_acts
        #: The final ack: ``None`` not yet in; else the MAV_RESULT or ``"timeout"``.
        self.ack_result: int | str | None = None
        self.check: ReleaseCheck | None = None
        #: Why d̂_l was stopped early (``None``: it was not).
        self.learning_stopped: str | None = None
        #: When the ack's outcome became known (the caller's clock, s).
        self.ack_t_s: float | None = None

    @property
    def refused(self) -> bool:
        """The autopilot refused the release or never answered in time."""
        return self.ack_result is not None and self.ack_result != _ACCEPTED

    @property
    def accepted(self) -> bool:
        return self.ack_result == _ACCEPTED

    def _stop_learning(self, why: str) -> None:
        if self.learning_stopped is None:
            self.learning_stopped = why
            self.law.stop_learning_signal()

    def on_ack(self, result: int | None, *, t_s: float | None = None) -> None:
        """The final ack (MAV_RESULT) or ``None`` for no ack within the timeout, known at
        ``t_s`` (the control clock, for the log)."""
        self.ack_result = "timeout" if result is None else int(result)
        self.ack_t_s = t_s
        if self.refused:
            self._stop_learning(f"release ack {self.ack_result}")

    def poll(self) -> ReleaseCheck | None:
        """Judge the physics once the window is long enough (then the same verdict)."""
        if self.check is None:
            self.check = judge_release(
                self.law.drop_window(),
                self.t0_s,
                mode=self.law.mode,
                mass_kg=self.mass_kg,
                vehicle_mass_kg=self._vehicle_mass_kg,
                hover_command=self._hover_command,
                check=self._check_cfg,
                design=self.law.design,
                dob_on=self._dob_on,
            )
            if (
                self.physics_acts
                and self.check is not None
                and self.check.outcome is ReleaseOutcome.UNCONFIRMED
            ):
                self._stop_learning(ReleaseOutcome.UNCONFIRMED.value)
        return self.check

    @property
    def due_s(self) -> float:
        """Time (control clock, s) at which the check can be judged."""
        return self.t0_s + self._check_cfg.delay_s

    @property
    def payload_after(self) -> PayloadAfter:
        """The payload state to persist now (see the module docstring's table)."""
        fell = self.check is not None and self.check.outcome is not ReleaseOutcome.UNCONFIRMED
        if not self.physics_acts:  # the ack alone decides
            if self.accepted:
                return PayloadAfter.RELEASED
            return PayloadAfter.RELEASE_PENDING
        if self.accepted:
            if self.check is None or not fell:
                return PayloadAfter.RELEASE_PENDING
            return PayloadAfter.RELEASED
        if self.refused:
            return PayloadAfter.RELEASE_PENDING if fell else PayloadAfter.ATTACHED
        return PayloadAfter.RELEASE_PENDING

    def to_json(self) -> dict[str, Any]:
        """For the ``release_check`` event and the drop reply."""
        return {
            "ack_result": self.ack_result,
            "ack_t_s": self.ack_t_s,
            "check": None if self.check is None else self.check.to_json(),
            "learning_stopped": self.learning_stopped,
            "payload_after": self.payload_after.value,
            "physics_acts": self.physics_acts,
        }
