"""Quadrotor plant: 3-D translational dynamics, fast attitude tracking, rotor lag, ground, payload.

Model (NED world frame, z down, ground plane at ``z = 0``):

* Attitude: the autopilot's rate/attitude loops are much faster than the position loop, so roll
  and pitch follow their setpoints as first-order lags with ``attitude_time_constant_s`` and yaw
  with ``yaw_time_constant_s`` (exactly discretised: ``x += (x_sp − x)·(1 − e^{−dt/τ})``).
* Rotors: the four rotors receive the same collective command ``u ∈ [0, 1]`` (differential
  thrust is inside the attitude model). The steady-state thrust fraction is
  ``f(u) = (1 − k)·u + k·u²`` (PX4 THR_MDL_FAC-style), the steady rotor speed is
  ``ω_ss = √f`` (normalised), the rotor speed lags with ``motor_time_constant_s`` and the total
  thrust is ``T = T_max·ω²`` along the body −z axis. Since the four rotors are identical under
  this model, one speed state stands for each of them.
* Drag: ``F = −(c₁ + c₂·|v|)·v`` (c₁ N/(m/s), c₂ N/(m/s)²).
* Ground contact: inelastic plane at ``z = 0`` with static friction: while the net force
  pushes into the ground the vehicle sits still and level; ``in_contact`` is the contact flag.
* Payload: rigidly hooked (no swing). :meth:`QuadPlant.schedule_release` frees it after
  ``release_delay_s ± U(release_jitter_s)``; the mass then steps down.

Rigid-body model (``attitude_model = "rigid_body"``, opt-in; the description above is the
default): the attitude is a state of a 6-DOF rigid body (unit quaternion body FRD → NED, body
rates ω) with diagonal inertia ``I`` and angular damping ``K_ω``:
``I·ω̇ = τ − K_ω·ω − ω × (I·ω)``. Four rotors (PX4 quad-X numbering: 0 front-right, 1 rear-left,
2 front-left, 3 rear-right) each lag their own command ``u_i`` with ``motor_time_constant_s``
(first order on the command, as SIH does) and give ``T_i = T_rotor·f(u_i)``; roll torque
``L·(−T₀ + T₁ + T₂ − T₃)``, pitch ``L·(T₀ − T₁ + T₂ − T₃)``, yaw ``Q·(f₀ + f₁ − f₂ − f₃)``. The
rotor commands come from the autopilot's inner loops (:mod:`sitl.attitude_control`), which run
inside :meth:`QuadPlant.advance` at ``inner_loop_rate_hz`` because they are faster than the
position tick; :meth:`QuadPlant.set_command` still takes the attitude setpoint and collective.
On the ground the body is held level with zero rates.

Integration: semi-implicit (symplectic) Euler at ``physics_rate_hz`` (≥ 500 Hz, default 1 kHz).
The fastest dynamics are the 0.05 s rotor and 0.07 s attitude lags, which are discretised
exactly; the remaining translational dynamics are a double integrator driven by those states, so
at dt = 1 ms the per-step error is O(dt·|ȧ|) ≈ 10⁻⁵ m/s — far below what RK4 would buy at 4× the
cost. Everything per step is plain Python floats (numpy small-array calls are 10× slower).
"""

from __future__ import annotations

import math
import random

from companion.wire.frames import euler_from_quat, quat_from_euler
from sitl.attitude_control import InnerLoop, RateGains
from sitl.config import GRAVITY_M_S2, PlantConfig
from sitl.plant_math import Quat

__all__ = ["QuadPlant", "thrust_fraction", "thrust_norm_for_fraction"]

_TWO_PI = 2.0 * math.pi


def thrust_fraction(u: float, k: float) -> float:
    """Steady-state thrust fraction of ``T_max`` for normalised command ``u`` (clamped 0..1)."""
    u = min(max(u, 0.0), 1.0)
    return (1.0 - k) * u + k * u * u


def thrust_norm_for_fraction(f: float, k: float) -> float:
    """Inverse of :func:`thrust_fraction`: command giving thrust fraction ``f`` (0..1)."""
    f = min(max(f, 0.0), 1.0)
    if k <= 1e-9:
        return f
    a = 1.0 - k
    return (-a + math.sqrt(a * a + 4.0 * k * f)) / (2.0 * k)


class QuadPlant:
    """The physical vehicle. Call :meth:`set_command` then :meth:`advance`.

    >>> p = QuadPlant(PlantConfig())
    >>> p.advance(1000)           # 1 s unpowered on the ground
    >>> p.z_m, p.in_contact
    (0.0, True)
    """

    def __init__(self, cfg: PlantConfig) -> None:
        self.cfg = cfg
        self.dt_s = 1.0 / cfg.physics_rate_hz
        self._rng = random.Random(cfg.seed * 7919 + 1)
        self._k = cfg.thrust_curve_quadratic
        self._t_max = cfg.max_thrust_n
        self._a_mot = 1.0 - math.exp(-self.dt_s / cfg.motor_time_constant_s)
        self._a_att = 1.0 - math.exp(-self.dt_s / cfg.attitude_time_constant_s)
        self._a_yaw = 1.0 - math.exp(-self.dt_s / cfg.yaw_time_constant_s)
        self.steps = 0
        self.x_m = self.y_m = self.z_m = 0.0
        self.vx_m_s = self.vy_m_s = self.vz_m_s = 0.0
        self.ax_m_s2 = self.ay_m_s2 = self.az_m_s2 = 0.0
        self.roll_rad = self.pitch_rad = self.yaw_rad = 0.0
        self.rotor_speed_norm = 0.0
        self.in_contact = True
        self.payload_attached = cfg.payload_mass_kg > 0.0
        self.payload_mass_kg = cfg.payload_mass_kg
        self.mass_kg = cfg.drone_mass_kg + cfg.payload_mass_kg
        self.release_at_s: float | None = None
        self.released_at_s: float | None = None
        self.charge_used_mah = 0.0
        self._u = 0.0
        self._w_ss = 0.0
        self._roll_sp = self._pitch_sp = self._yaw_sp = 0.0
        self.rigid = cfg.attitude_model == "rigid_body"
        if self.rigid:
            self._init_rigid(cfg)

    def _init_rigid(self, cfg: PlantConfig) -> None:
        self.q: Quat = (1.0, 0.0, 0.0, 0.0)
        self.rates_rad_s = (0.0, 0.0, 0.0)
        self.rotor_cmd = [0.0, 0.0, 0.0, 0.0]  # what the inner loop commands, 0..1
        self.rotor_state = [0.0, 0.0, 0.0, 0.0]  # lagged commands, 0..1
        self.inner = InnerLoop(RateGains.px4_default(), rate_hz=cfg.inner_loop_rate_hz)
        self._inner_every = max(1, round(cfg.physics_rate_hz / cfg.inner_loop_rate_hz))
        self._q_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self._gyro_rng = random.Random(cfg.seed * 6151 + 5)
        self.body_torque_n_m = (0.0, 0.0, 0.0)

    @property
    def time_s(self) -> float:
        """Simulated time, s (integer number of physics steps × dt)."""
        return self.steps * self.dt_s

    @property
    def thrust_n(self) -> float:
        """Current total rotor thrust, N."""
        return self._t_max * self.rotor_speed_norm * self.rotor_speed_norm

    @property
    def thrust_cmd_norm(self) -> float:
        """Collective command currently applied, 0..1."""
        return self._u

    def hover_thrust_true(self) -> float:
        """Normalised command that balances the current mass in steady level hover."""
        return thrust_norm_for_fraction(self.mass_kg * GRAVITY_M_S2 / self._t_max, self._k)

    def set_command(self, *, thrust_norm: float, roll_rad: float, pitch_rad: float,
                    yaw_rad: float) -> None:
        """Set collective command (0..1, clamped) and attitude setpoint (rad, NED/FRD)."""
        u = thrust_norm if math.isfinite(thrust_norm) else 0.0
        self._u = min(max(u, 0.0), 1.0)
        self._w_ss = math.sqrt(thrust_fraction(self._u, self._k))
        if math.isfinite(roll_rad):
            self._roll_sp = roll_rad
        if math.isfinite(pitch_rad):
            self._pitch_sp = pitch_rad
        if math.isfinite(yaw_rad):
            self._yaw_sp = yaw_rad
        if self.rigid:
            self._q_sp = quat_from_euler(self._roll_sp, self._pitch_sp, self._yaw_sp)

    def schedule_release(self) -> float | None:
        """Open the hook now; return the time (s) the payload will be free, ``None`` if none."""
        if not self.payload_attached or self.release_at_s is not None:
            return self.release_at_s
        jitter = self.cfg.release_jitter_s
        delay = self.cfg.release_delay_s + (self._rng.uniform(-jitter, jitter) if jitter else 0.0)
        self.release_at_s = self.time_s + max(delay, 0.0)
        return self.release_at_s

    def advance(self, n_steps: int) -> None:
        """Integrate ``n_steps`` physics steps with the current command."""
        if self.rigid:
            self._advance_rigid(n_steps)
            return
        dt = self.dt_s
        g = GRAVITY_M_S2
        a_mot, a_att, a_yaw = self._a_mot, self._a_att, self._a_yaw
        c1, c2 = self.cfg.drag_coefficient, self.cfg.drag_quadratic_coefficient
        t_max, w_ss = self._t_max, self._w_ss
        roll_sp, pitch_sp, yaw_sp = self._roll_sp, self._pitch_sp, self._yaw_sp
        x, y, z = self.x_m, self.y_m, self.z_m
        vx, vy, vz = self.vx_m_s, self.vy_m_s, self.vz_m_s
        ax = ay = az = 0.0
        roll, pitch, yaw = self.roll_rad, self.pitch_rad, self.yaw_rad
        w = self.rotor_speed_norm
        contact = self.in_contact
        m = self.mass_kg
        steps = self.steps
        release_step = -1
        if self.release_at_s is not None and self.payload_attached:
            release_step = math.ceil(self.release_at_s / dt - 1e-9)
        w_sum = 0.0
        for _ in range(n_steps):
            steps += 1
            if steps == release_step or (0 <= release_step < steps):
                m = self.cfg.drone_mass_kg
                self.payload_attached = False
                self.released_at_s = steps * dt
                release_step = -1
            w += (w_ss - w) * a_mot
            w_sum += w * w
            thrust = t_max * w * w
            if contact:
                roll = pitch = 0.0
            else:
                roll += (roll_sp - roll) * a_att
                pitch += (pitch_sp - pitch) * a_att
            yaw += ((yaw_sp - yaw + math.pi) % _TWO_PI - math.pi) * a_yaw
            sr, cr = math.sin(roll), math.cos(roll)
            sp, cp = math.sin(pitch), math.cos(pitch)
            sy, cy = math.sin(yaw), math.cos(yaw)
            # body z axis (down) expressed in NED for ZYX Euler angles
            bx = cy * sp * cr + sy * sr
            by = sy * sp * cr - cy * sr
            bz = cp * cr
            drag = c1 + c2 * math.sqrt(vx * vx + vy * vy + vz * vz)
            inv_m = 1.0 / m
            ax = (-thrust * bx - drag * vx) * inv_m
            ay = (-thrust * by - drag * vy) * inv_m
            az = g + (-thrust * bz - drag * vz) * inv_m
            if contact:
                if az >= 0.0:
                    vx = vy = vz = 0.0
                    ax = ay = az = 0.0
                    continue
                contact = False
            vx += ax * dt
            vy += ay * dt
            vz += az * dt
            x += vx * dt
            y += vy * dt
            z += vz * dt
            if z >= 0.0:
                z = 0.0
                vx = vy = vz = 0.0
                contact = True
        if yaw > math.pi or yaw < -math.pi:
            yaw = (yaw + math.pi) % _TWO_PI - math.pi
        self.x_m, self.y_m, self.z_m = x, y, z
        self.vx_m_s, self.vy_m_s, self.vz_m_s = vx, vy, vz
        self.ax_m_s2, self.ay_m_s2, self.az_m_s2 = ax, ay, az
        self.roll_rad, self.pitch_rad, self.yaw_rad = roll, pitch, yaw
        self.rotor_speed_norm = w
        self.in_contact = contact
        self.mass_kg = m
        if not self.payload_attached:
            self.payload_mass_kg = 0.0
        self.steps = steps
        # battery: current ≈ 20 A per rotor at full thrust, ∝ thrust^1.5 (momentum theory)
        if n_steps:
            f_mean = w_sum / n_steps
            current_a = 80.0 * f_mean * math.sqrt(f_mean)
            self.charge_used_mah += current_a * n_steps * dt / 3.6

    def _advance_rigid(self, n_steps: int) -> None:
        """The rigid-body model (see the module docstring), ``n_steps`` physics steps."""
        cfg = self.cfg
        dt = self.dt_s
        g = GRAVITY_M_S2
        k = self._k
        a_mot = self._a_mot
        t_rot = self._t_max / 4.0
        arm, q_max = cfg.arm_length_m, cfg.rotor_yaw_torque_max_n_m
        ixx, iyy, izz = cfg.inertia_xx_kg_m2, cfg.inertia_yy_kg_m2, cfg.inertia_zz_kg_m2
        kdw = cfg.angular_damping_n_m_s
        c1, c2 = cfg.drag_coefficient, cfg.drag_quadratic_coefficient
        gyro_sd = cfg.gyro_noise_rad_s
        inner, every = self.inner, self._inner_every
        x, y, z = self.x_m, self.y_m, self.z_m
        vx, vy, vz = self.vx_m_s, self.vy_m_s, self.vz_m_s
        ax = ay = az = 0.0
        qw, qx, qy, qz = self.q
        p, q, r = self.rates_rad_s
        u = self.rotor_state
        u_sp = self.rotor_cmd
        contact = self.in_contact
        m = self.mass_kg
        steps = self.steps
        release_step = -1
        if self.release_at_s is not None and self.payload_attached:
            release_step = math.ceil(self.release_at_s / dt - 1e-9)
        f_sum = 0.0
        tau_x = tau_y = tau_z = 0.0
        for _ in range(n_steps):
            if steps % every == 0:
                if gyro_sd > 0.0:
                    gr = self._gyro_rng.gauss
                    meas = (p + gr(0.0, gyro_sd), q + gr(0.0, gyro_sd), r + gr(0.0, gyro_sd))
                else:
                    meas = (p, q, r)
                u_sp = inner.update(q=(qw, qx, qy, qz), rates=meas, q_sp=self._q_sp,
                                    thrust_norm=self._u, landed=contact)
            steps += 1
            if steps == release_step or (0 <= release_step < steps):
                m = cfg.drone_mass_kg
                self.payload_attached = False
                self.released_at_s = steps * dt
                release_step = -1
            f0 = f1 = f2 = f3 = 0.0
            for i in range(4):
                u[i] += (u_sp[i] - u[i]) * a_mot
            f0 = (1.0 - k) * u[0] + k * u[0] * u[0]
            f1 = (1.0 - k) * u[1] + k * u[1] * u[1]
            f2 = (1.0 - k) * u[2] + k * u[2] * u[2]
            f3 = (1.0 - k) * u[3] + k * u[3] * u[3]
            f_sum += 0.25 * (f0 + f1 + f2 + f3)
            thrust = t_rot * (f0 + f1 + f2 + f3)
            tau_x = arm * t_rot * (-f0 + f1 + f2 - f3)
            tau_y = arm * t_rot * (f0 - f1 + f2 - f3)
            tau_z = q_max * (f0 + f1 - f2 - f3)
            # body z axis in NED (third column of the rotation matrix)
            bx = 2.0 * (qx * qz + qw * qy)
            by = 2.0 * (qy * qz - qw * qx)
            bz = 1.0 - 2.0 * (qx * qx + qy * qy)
            drag = c1 + c2 * math.sqrt(vx * vx + vy * vy + vz * vz)
            inv_m = 1.0 / m
            ax = (-thrust * bx - drag * vx) * inv_m
            ay = (-thrust * by - drag * vy) * inv_m
            az = g + (-thrust * bz - drag * vz) * inv_m
            if contact:
                if az >= 0.0:
                    vx = vy = vz = 0.0
                    ax = ay = az = 0.0
                    p = q = r = 0.0
                    continue
                contact = False
            # angular dynamics: I ω̇ = τ − K ω − ω × I ω (diagonal I)
            p += (tau_x - kdw * p - (q * r * (izz - iyy))) / ixx * dt
            q += (tau_y - kdw * q - (r * p * (ixx - izz))) / iyy * dt
            r += (tau_z - kdw * r - (p * q * (iyy - ixx))) / izz * dt
            # q ← q ⊗ exp(ω dt / 2)
            ang = math.sqrt(p * p + q * q + r * r) * dt
            if ang > 1e-12:
                s_half = math.sin(0.5 * ang) / ang * dt
                dw, dx, dy, dz = math.cos(0.5 * ang), p * s_half, q * s_half, r * s_half
                qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz,
                                  qw * dx + qx * dw + qy * dz - qz * dy,
                                  qw * dy - qx * dz + qy * dw + qz * dx,
                                  qw * dz + qx * dy - qy * dx + qz * dw)
                n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                qw, qx, qy, qz = qw * n, qx * n, qy * n, qz * n
            vx += ax * dt
            vy += ay * dt
            vz += az * dt
            x += vx * dt
            y += vy * dt
            z += vz * dt
            if z >= 0.0:
                z = 0.0
                vx = vy = vz = 0.0
                p = q = r = 0.0
                yaw = euler_from_quat(qw, qx, qy, qz)[2]
                qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
                contact = True
        self.x_m, self.y_m, self.z_m = x, y, z
        self.vx_m_s, self.vy_m_s, self.vz_m_s = vx, vy, vz
        self.ax_m_s2, self.ay_m_s2, self.az_m_s2 = ax, ay, az
        self.q = (qw, qx, qy, qz)
        self.rates_rad_s = (p, q, r)
        self.rotor_cmd = u_sp
        self.body_torque_n_m = (tau_x, tau_y, tau_z)
        self.roll_rad, self.pitch_rad, self.yaw_rad = euler_from_quat(*self.q)
        f_now = 0.25 * sum((1.0 - k) * c + k * c * c for c in u)
        self.rotor_speed_norm = math.sqrt(max(f_now, 0.0))
        self.in_contact = contact
        self.mass_kg = m
        if not self.payload_attached:
            self.payload_mass_kg = 0.0
        self.steps = steps
        if n_steps:
            f_mean = f_sum / n_steps
            current_a = 80.0 * f_mean * math.sqrt(f_mean)
            self.charge_used_mah += current_a * n_steps * dt / 3.6

    def battery_voltage_v(self) -> float:
        """Terminal voltage of the LiPo: open-circuit 4.2→3.5 V/cell plus 15 mΩ/cell sag, V."""
        used = min(self.charge_used_mah / self.cfg.battery_capacity_mah, 1.0)
        f = self.rotor_speed_norm * self.rotor_speed_norm
        current_a = 80.0 * f * math.sqrt(f)
        cells = self.cfg.battery_cells
        return cells * (4.2 - 0.7 * used) - 0.015 * cells * current_a
