"""The per-sample control law: baseline C, xy hold and the DOB.

No I/O, no asyncio and no daemon configuration: :class:`ControlLaw` is configured by a small
typed :class:`LawConfig` and stepped once per mocap pose by the flight sequencer
(:mod:`companion.flight.sequencer`), in the daemon and in the in-process flights alike.

Signals per actuation mode (docs/ARCHITECTURE.md, "Signals of the DOB"):

* ``thrust``: C is the PX4-style altitude controller (``companion.control.baseline``); its
  output deviation from the hover thrust is ``u_a1``; the DOB gives ``u_a2 = u_a1 − d̂_a`` and
  the commanded collective thrust is ``hover + u_a2`` (tilt-compensated, limited). xy is held by
  a PX4-like cascade (P on position, PID on velocity) giving small roll/pitch angles; yaw held.
* ``position``: the autopilot's position controller is the baseline, ``u_a1 = z_ref`` and
  ``u_a2 = z_ref − d̂_a`` is sent as the altitude setpoint (``z_ned = −u_a2``); xy held.

The DOB runs in deviation variables about the operating point at the instant it is enabled
(``z − z_op``, ``u − u_op``) from a zero state, so enabling it in a steady hover is bumpless:
d̂ starts at exactly 0 and the command is continuous. Standard and hybrid share one observer
(same M and Q): switching between them keeps its state, so the DOB that hovered is the one
that flies the drop. The hybrid DOB's learning signal d̂_l is loaded at the release and starts
at the sample after :meth:`ControlLaw.begin_drop`, which the daemon calls at the instant the
release command is sent (the paper's Algorithm 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.baseline import AltitudeController, AltitudeGains
from companion.control.design import G_M_S2, DobDesign
from companion.control.dob import DobLimits, DobSample, HybridDOB
from companion.control.filters import LowPassDerivative
from companion.control.lti import DiscreteTF
from companion.wire.mission import ActuationMode, DobSetting

__all__ = [
    "ControlLaw",
    "ControlOutput",
    "DobRecord",
    "DropWindow",
    "LawConfig",
    "Setpoint",
    "XyHoldGains",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class XyHoldGains:
    """The thrust mode's xy position hold: P on position (1/s), PID on velocity (1/s², 1/s³ and
    1/s), velocity setpoint limit (m/s). Values come from the daemon's config (``[control]``
    ``xy_*``, PX4's MPC_XY_* defaults), the one place they are set."""

    p: float
    vel_p: float
    vel_i: float
    vel_d: float
    vel_max_m_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class LawConfig:
    """What the control law needs to know besides its DOB design.

    ``mode``: the actuation mode (must be the design's); ``dob_limits``: magnitude and rate
    limits of d̂ in DOB-channel units (normalised thrust or metres); ``thrust_min`` /
    ``thrust_max``: the collective thrust command's limits (normalised 0..1);
    ``max_tilt_deg``: the xy hold's tilt limit; ``default_alt_m``: the altitude reference
    before one is set (m); ``window_s``: the drop window recorded from the release (s);
    ``dob_off_ramp_s``: switching the DOB off fades out the estimate it held over this time
    (s; 0: at once) so the command does not step. Built by
    :meth:`companion.config.CompanionConfig.law_config`, which holds the defaults.
    """

    mode: ActuationMode
    dob_limits: DobLimits
    xy: XyHoldGains
    thrust_min: float
    thrust_max: float
    max_tilt_deg: float
    default_alt_m: float
    window_s: float
    dob_off_ramp_s: float


@dataclass(frozen=True, slots=True, kw_only=True)
class Setpoint:
    """One offboard setpoint. Thrust mode uses ``thrust_norm`` and the angles (degrees, NED
    yaw); position mode uses the NED position (metres). Both carry the xy hold target."""

    t_s: float
    mode: ActuationMode
    thrust_norm: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    x_ned_m: float
    y_ned_m: float
    z_ned_m: float

    def to_log(self) -> dict[str, Any]:
        if self.mode == "thrust":
            return {
                "t_s": self.t_s,
                "mode": self.mode,
                "thrust_norm": self.thrust_norm,
                "roll_deg": self.roll_deg,
                "pitch_deg": self.pitch_deg,
                "yaw_deg": self.yaw_deg,
            }
        return {
            "t_s": self.t_s,
            "mode": self.mode,
            "x_ned_m": self.x_ned_m,
            "y_ned_m": self.y_ned_m,
            "z_ned_m": self.z_ned_m,
            "yaw_deg": self.yaw_deg,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class DobRecord:
    """The DOB internals of one sample (``/dob`` channel), DOB-channel units."""

    t_s: float
    dob: DobSetting
    mode: ActuationMode
    z_m: float
    z_ref_m: float
    u_a1: float
    d_hat_o: float
    d_hat_l: float
    d_hat_a: float
    u_a2: float
    limited: bool

    def to_log(self) -> dict[str, Any]:
        return {f: getattr(self, f) for f in self.__slots__}


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlOutput:
    setpoint: Setpoint
    dob: DobRecord
    #: Names of the limits that fired on this sample: ``dob`` (DOB output magnitude/rate),
    #: ``thrust`` (command clamped), ``tilt`` (xy hold), ``anti_windup`` (C saturated, its
    #: altitude integrator frozen).
    limits: tuple[str, ...]


@dataclass(frozen=True)
class DropWindow:
    """Samples of the drop window: time (s, from the release command), z and z_ref (m) and
    the observer's disturbance estimate d̂_o (DOB-channel units; with the DOB off, the
    estimate of the observer run from the release without acting, see
    :meth:`ControlLaw.begin_drop`)."""

    t_s: NDArray[np.float64]
    z_m: NDArray[np.float64]
    z_ref_m: NDArray[np.float64]
    d_hat_o: NDArray[np.float64]


class _XyHold:
    """PX4-like xy hold: P on position → velocity setpoint, PID on velocity → acceleration,
    mapped to roll/pitch (NED, FRD body) for the held yaw. Mocap frame in, x fwd / y left."""

    def __init__(self, gains: XyHoldGains, max_tilt_deg: float) -> None:
        self._p, self._vp, self._vi, self._vd = gains.p, gains.vel_p, gains.vel_i, gains.vel_d
        self._vmax = gains.vel_max_m_s
        self._tilt_max = math.radians(max_tilt_deg)
        self._vel = (LowPassDerivative(5.0), LowPassDerivative(5.0))
        self._acc = (LowPassDerivative(5.0), LowPassDerivative(5.0))
        self._integ = [0.0, 0.0]

    def reset(self, xy_ned: tuple[float, float]) -> None:
        for i in range(2):
            self._vel[i].reset(xy_ned[i])
            self._acc[i].reset(0.0)
            self._integ[i] = 0.0

    def step(
        self,
        xy_ned: tuple[float, float],
        target_ned: tuple[float, float],
        yaw_rad: float,
        dt_s: float,
    ) -> tuple[float, float, bool]:
        acc = [0.0, 0.0]
        for i in range(2):
            v = self._vel[i].update(xy_ned[i], dt_s)
            dv = self._acc[i].update(v, dt_s)
            v_sp = max(-self._vmax, min(self._vmax, self._p * (target_ned[i] - xy_ned[i])))
            ev = v_sp - v
            acc[i] = self._vp * ev + self._integ[i] - self._vd * dv
            self._integ[i] = max(-1.0, min(1.0, self._integ[i] + self._vi * ev * dt_s))
        # NED acceleration -> body (forward, right) -> pitch (nose up = backwards), roll.
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        a_fwd = cy * acc[0] + sy * acc[1]
        a_right = -sy * acc[0] + cy * acc[1]
        pitch = -math.atan2(a_fwd, G_M_S2)
        roll = math.atan2(a_right, G_M_S2)
        limited = max(abs(pitch), abs(roll)) > self._tilt_max
        pitch = max(-self._tilt_max, min(self._tilt_max, pitch))
        roll = max(-self._tilt_max, min(self._tilt_max, roll))
        return roll, pitch, limited


def _tf(c: Any, dt_s: float) -> DiscreteTF:
    return DiscreteTF.from_z_inverse(list(c.num), list(c.den), dt_s)


class ControlLaw:
    """Baseline C + xy hold + standard/hybrid DOB, stepped once per mocap sample.

    ``config``: mode, limits and gains; ``design``: the DOB design of that mode (its sample
    time is the law's); ``hover_thrust``: the autopilot's hover thrust (normalised 0..1,
    thrust mode only).
    """

    def __init__(self, config: LawConfig, design: DobDesign, *, hover_thrust: float = 0.5) -> None:
        if design.mode != config.mode:
            raise ValueError(f"design is for {design.mode!r}, config mode is {config.mode!r}")
        self.config = config
        self.design = design
        self.mode: ActuationMode = config.mode
        self.hover_thrust = float(hover_thrust)
        self.dt_s = design.dt_s
        self._dob = HybridDOB(
            m=_tf(design.m, self.dt_s), q=_tf(design.q, self.dt_s), limits=config.dob_limits
        )
        self._baseline = AltitudeController(
            AltitudeGains(
                MPC_THR_HOVER=self.hover_thrust,
                MPC_THR_MIN=config.thrust_min,
                MPC_THR_MAX=config.thrust_max,
            ),
            dt_s=self.dt_s,
        )
        self._xy = _XyHold(config.xy, config.max_tilt_deg)
        self.dob_mode: DobSetting = DobSetting.NONE
        self._z_op = 0.0
        self._u_op = 0.0
        self._last_u_a1 = 0.0
        self._last_z: float | None = None
        self._last_t: float | None = None
        self.z_ref_m = config.default_alt_m
        self._target_ned = (0.0, 0.0)
        self.yaw_deg = 0.0
        self._drop_t0: float | None = None
        self._window: list[tuple[float, float, float, float]] = []
        self._last_sample: tuple[float, float, float, float] | None = None
        #: The DOB is off but the observer runs from the release, estimating without acting.
        self._observing = False  # (also cleared by engage and set_dob)
        self._last_u_a2 = 0.0
        #: The command on the DOB channel at the last release (thrust mode: the normalised
        #: collective thrust, hover + u_a2; position mode: the altitude setpoint, m).
        self.drop_command_u = math.nan
        self._window_n = round(config.window_s / self.dt_s)
        self._last_seq: int | None = None
        self._max_gap_samples = max(2, round(1.0 / self.dt_s))
        #: Mocap frames that never reached :meth:`step` (gaps in ``seq``), counted.
        self.missed_samples = 0
        #: The DOB estimate held when the DOB was switched off, fading to 0 by ``_hold_step``
        #: per sample (DOB-channel units): subtracted from C's output like d̂_a was.
        self._hold = 0.0
        self._hold_step = 0.0
        self._last_d_a = 0.0

    # ---------------------------------------------------------------- references and resets
    def set_reference(self, *, z_ref_m: float, x_m: float, y_m: float, yaw_deg: float) -> None:
        """Hold point in the mocap frame (x fwd, y left, z up, m) and NED yaw (degrees)."""
        self.z_ref_m = float(z_ref_m)
        self._target_ned = (float(x_m), -float(y_m))
        self.yaw_deg = float(yaw_deg)

    @property
    def reference_xy_m(self) -> tuple[float, float]:
        """The xy hold point in the mocap frame (x fwd, y left), m."""
        return self._target_ned[0], -self._target_ned[1]

    def engage(
        self, *, z_m: float, xy_m: tuple[float, float], thrust_norm: float | None = None
    ) -> None:
        """Start closed-loop control bumplessly from the current state (offboard entry):
        the altitude integrator is set so that C outputs ``thrust_norm`` (default hover)."""
        thrust = self.hover_thrust if thrust_norm is None else thrust_norm
        self._baseline.reset(z_m=z_m, thrust_norm=thrust)
        self._xy.reset((xy_m[0], -xy_m[1]))
        self._last_z, self._last_t = z_m, None
        self._last_u_a1 = self.z_ref_m if self.mode == "position" else thrust - self.hover_thrust
        self._observing = False
        if self.dob_mode != "none":
            self._enable_dob(z_m)

    def set_dob(self, dob: DobSetting) -> None:
        """Switch the DOB setting, bumplessly.

        ``none`` → ``standard``/``hybrid`` starts the observer in deviation variables from a
        zero state (d̂ = 0, the command continuous). ``standard`` ↔ ``hybrid`` keeps the
        observer running as it is (same M, Q and state, so the offset it has absorbed stays
        in the command): the hybrid DOB only adds d̂_l, which :meth:`begin_drop` loads and
        starts; going back to ``standard`` stops d̂_l. ``none`` switches the observer off
        without a step in the command: in thrust mode the estimate it held moves into C's
        integrator (C holds it from then on); in position mode (C is the autopilot's) it stays
        in the command and fades out linearly over ``dob_off_ramp_s`` while the autopilot's
        loop takes it over; :attr:`dob_switch_done` says when it has gone.
        """
        if dob == self.dob_mode:
            return
        was = self.dob_mode
        self.dob_mode = dob
        if dob != "hybrid":
            self._dob.stop_learning_signal()
        if was == "none" and dob != "none":
            self._observing = False
            self._enable_dob(self._last_z if self._last_z is not None else self.z_ref_m)
        elif dob == "none" and self.mode == "thrust":
            # C takes the estimate over exactly: its integrator moves by what d̂_a held
            self._observing = False
            self._baseline.shift_output(-self._last_d_a)
            self._last_d_a = 0.0
        elif dob == "none":
            self._observing = False
            self._hold += self._last_d_a
            self._last_d_a = 0.0
            n = max(1, round(self.config.dob_off_ramp_s / self.dt_s))
            self._hold_step = abs(self._hold) / n if self.config.dob_off_ramp_s > 0 else math.inf

    @property
    def dob_switch_done(self) -> bool:
        """No estimate of a DOB switched off is still fading out of the command."""
        return self._hold == 0.0

    def _enable_dob(self, z_m: float) -> None:
        """Start the observer in deviation variables about an operating point. Thrust mode:
        where the vehicle is (C's integrator, outside the DOB, takes it to the reference).
        Position mode: P̂ maps the altitude setpoint to the altitude with unit DC gain and no C
        is outside the DOB, so the operating point is the setpoint itself (z_op = u_op = the
        reference): an altitude offset at the switch-on is then a disturbance the DOB removes,
        instead of an operating point it would hold."""
        self._dob.reset()
        self._last_d_a = 0.0
        self._u_op = self._last_u_a1
        self._z_op = self._u_op if self.mode == "position" else z_m

    # ---------------------------------------------------------------- drop
    def begin_drop(
        self, d_l: Sequence[float] | NDArray[np.float64] | None, dob: DobSetting, t_s: float
    ) -> None:
        """Call at the instant the release command is sent: switches the DOB setting (see
        :meth:`set_dob`: from the standard DOB running in the hover the observer state is
        kept), loads and starts the hybrid learning signal ``d_l`` (DOB-channel units, one
        per sample, from the next sample on) and opens the drop window. With the DOB off
        (``none``) the observer starts here from a zero state and only estimates (its Q sees
        the command actually sent, nothing is compensated), so the window's d̂_o shows the
        payload's weight leaving in every setting (the release check,
        :mod:`companion.flight.release_check`)."""
        if dob == "hybrid" and d_l is None:
            raise ValueError("the hybrid DOB needs a learning signal")
        self.set_dob(dob)
        if dob == "hybrid" and d_l is not None:
            self._dob.load_learning_signal(np.asarray(d_l, dtype=float))
            self._dob.start_learning_signal()
        if dob == "none":
            self._enable_dob(self._last_z if self._last_z is not None else self.z_ref_m)
            self._observing = True
        self.drop_command_u = self._last_u_a2 + (
            self.hover_thrust if self.mode == "thrust" else 0.0
        )
        self._drop_t0 = float(t_s)
        self._window = [self._last_sample] if self._last_sample is not None else []

    def stop_learning_signal(self) -> bool:
        """Stop d̂_l now (a refused or unconfirmed release): from the next sample the hybrid
        DOB runs as the standard one, the observer state kept. ``True`` if a signal was
        still playing."""
        playing = self._dob.learning_active
        self._dob.stop_learning_signal()
        return playing

    @property
    def learning_signal_active(self) -> bool:
        """d̂_l is playing (samples remain)."""
        return self._dob.learning_active

    @property
    def drop_t0_s(self) -> float | None:
        """Time (s) of the release command of the current/last drop."""
        return self._drop_t0

    @property
    def drop_elapsed_s(self) -> float:
        """Time (s) from the release command to the newest sample of the drop window (−inf
        before a release)."""
        if self._drop_t0 is None or not self._window:
            return -math.inf
        return self._window[-1][0] - self._drop_t0

    @property
    def drop_active(self) -> bool:
        return self._drop_t0 is not None and not self.drop_window_done

    @property
    def drop_window_done(self) -> bool:
        """The window covers ``[t0, t0 + (N − 1)·Ts]`` (N = window_s/Ts samples)."""
        if self._drop_t0 is None or not self._window:
            return False
        return self._window[-1][0] - self._drop_t0 >= (self._window_n - 1) * self.dt_s - 1e-6

    def drop_window(self) -> DropWindow:
        """Samples from the last one before the release to the end of the window (absolute
        times, s; ``compute_drop_metrics`` takes them with ``t_release_s = drop_t0_s``)."""
        w = np.asarray(self._window, dtype=float).reshape(-1, 4)
        return DropWindow(t_s=w[:, 0], z_m=w[:, 1], z_ref_m=w[:, 2], d_hat_o=w[:, 3])

    # ---------------------------------------------------------------- the per-sample step
    def step(
        self,
        z_m: float,
        xy_m: tuple[float, float],
        t_s: float,
        *,
        seq: int | None = None,
        excitation: float = 0.0,
    ) -> ControlOutput:
        """One control sample from a mocap pose (z up, m; xy mocap frame, m; t_s seconds).

        ``excitation`` (DOB-channel units) is added to the command after C, as a known input:
        the DOB's Q sees it as part of the command (``u_a2 = u_a1 + r − d̂_a``), so the DOB
        does not estimate the excitation as a disturbance and cancel it, while it goes on
        rejecting the real one. ``u_a1`` stays C's output.

        ``seq`` is the pose's mocap frame counter. When frames were lost or superseded on the
        way (a gap in ``seq`` of up to one second), the hybrid learning signal skips the
        samples that were due meanwhile, so d̂_l stays indexed by time since the release.
        """
        # Discrete-time design: every sample is one Ts (the mocap rate), whatever the
        # arrival jitter of the pose; t_s only stamps the logs and the drop window.
        dt_s = self.dt_s
        if seq is not None:
            last, self._last_seq = self._last_seq, seq
            if last is not None:
                gap = (seq - last) & 0xFFFFFFFF
                if 1 < gap <= self._max_gap_samples:
                    self.missed_samples += gap - 1
                    self._dob.skip_learning_samples(gap - 1)
        self._last_t = t_s
        self._last_z = z_m
        limits: list[str] = []
        xy_ned = (xy_m[0], -xy_m[1])
        if self.mode == "thrust":
            thrust_c = self._baseline.step(z_m=z_m, z_ref_m=self.z_ref_m)
            u_a1 = thrust_c - self.hover_thrust
            if self._baseline.saturated:  # C's thrust at its limit: integrator frozen
                limits.append("anti_windup")
        else:
            u_a1 = self.z_ref_m
        # the command C's output stands for: minus what a switched-off DOB still holds
        u_cmd = u_a1
        if self._hold != 0.0:
            u_cmd = u_a1 - self._hold
            step = min(abs(self._hold), self._hold_step)
            self._hold = (
                0.0 if step >= abs(self._hold) else self._hold - math.copysign(step, self._hold)
            )
        self._last_u_a1 = u_cmd
        u_cmd += excitation
        if self.dob_mode == "none":
            d_o = d_l = d_a = 0.0
            u_a2 = u_cmd
            dob_limited = False
            if self._observing:
                d_o = self._dob.observe(z_m - self._z_op, u_cmd - self._u_op)
        else:
            s: DobSample = self._dob.step(z_m - self._z_op, u_cmd - self._u_op)
            d_o, d_l, d_a, dob_limited = s.d_hat_o, s.d_hat_l, s.d_hat_a, bool(s.limited)
            u_a2 = u_cmd - d_a
            self._last_d_a = d_a
        self._last_u_a2 = u_a2
        if dob_limited:
            limits.append("dob")
        yaw_rad = math.radians(self.yaw_deg)
        if self.mode == "thrust":
            roll, pitch, tilt_limited = self._xy.step(xy_ned, self._target_ned, yaw_rad, dt_s)
            if tilt_limited:
                limits.append("tilt")
            raw = (self.hover_thrust + u_a2) / max(0.5, math.cos(roll) * math.cos(pitch))
            lo, hi = self.config.thrust_min, self.config.thrust_max
            thrust = min(hi, max(lo, raw))
            if thrust != raw or thrust >= hi or thrust <= lo:  # clamped here or in C
                limits.append("thrust")
            sp = Setpoint(
                t_s=t_s,
                mode=ActuationMode.THRUST,
                thrust_norm=thrust,
                roll_deg=math.degrees(roll),
                pitch_deg=math.degrees(pitch),
                yaw_deg=self.yaw_deg,
                x_ned_m=self._target_ned[0],
                y_ned_m=self._target_ned[1],
                z_ned_m=-self.z_ref_m,
            )
        else:
            sp = Setpoint(
                t_s=t_s,
                mode=ActuationMode.POSITION,
                thrust_norm=math.nan,
                roll_deg=0.0,
                pitch_deg=0.0,
                yaw_deg=self.yaw_deg,
                x_ned_m=self._target_ned[0],
                y_ned_m=self._target_ned[1],
                z_ned_m=-u_a2,
            )
        rec = DobRecord(
            t_s=t_s,
            dob=self.dob_mode,
            mode=self.mode,
            z_m=z_m,
            z_ref_m=self.z_ref_m,
            u_a1=u_a1,
            d_hat_o=d_o if self.dob_mode != "none" else 0.0,
            d_hat_l=d_l,
            d_hat_a=d_a,
            u_a2=u_a2,
            limited=dob_limited,
        )
        self._last_sample = (t_s, z_m, self.z_ref_m, d_o)
        if self._drop_t0 is not None and not self.drop_window_done:
            self._window.append(self._last_sample)
        return ControlOutput(setpoint=sp, dob=rec, limits=tuple(limits))
