"""The PX4 SIH test rig: PX4 SITL as the vehicle, with mocap, a payload and faults around it.

Composition (one process, a few threads):

- :class:`~sitl.px4sih.launcher.Px4Process`: PX4 v1.16 with SIH (quadrotor X), headless, a
  fresh root file system, parameters from ``PX4_PARAM_<NAME>``;
- :class:`~sitl.px4sih.links.GroundLink`: the rig's ground station on PX4's GCS link; SIH's
  ground truth (HIL_STATE_QUATERNION, raised to ``truth_rate_hz``), parameters, pre-arm state;
- mocap: a thread that every ``1/mocap_rate_hz`` takes the newest truth sample that is at
  least ``mocap_latency_s`` old, adds Gaussian position noise (``mocap_noise_m``, seeded) and
  publishes it as a :mod:`companion.wire.pose` record on ``vicon/<subject>/pose`` through
  :class:`sitl.mocap_publisher.MocapPublisher` (so ``mocap_dropout`` and ``malformed_poses``
  act as in the built-in SITL). ``t_us`` is the truth sample's arrival time (the capture);
- :class:`~sitl.px4sih.links.ApiProxy`: the client's (daemon's) API link to PX4, through which
  the MAVLink packet faults act (``mavlink_loss``, ``mavlink_latency``, ``link_cut``);
- the payload, emulated by SIH's mass. PX4 starts with ``SIH_MASS = vehicle_mass_kg +
  payload_kg``. When the client sends a release — DO_GRIPPER with action release (param2 =
  0), DO_SET_SERVO on ``release_servo`` with PWM ≥ ``release_pwm_min``, or DO_SET_ACTUATOR
  with an actuator value above 0.5, as COMMAND_LONG or COMMAND_INT — the proxy forwards it to
  PX4 unchanged (PX4 acks it as it would on a vehicle) and the rig, ``release_delay_s`` later,
  sets ``SIH_MASS = vehicle_mass_kg`` with PARAM_SET on its ground link and checks PX4's echo.
  SIH reads the parameter at once, so the vehicle is lighter from that physics step on;
- the estimator: ``vision`` (a mocap lab: EKF2 fuses the VISION_POSITION_ESTIMATE that the
  client forwards — position, height and yaw; no GNSS, barometer or magnetometer; the rig sets
  the EKF's global origin to SIH's origin so Hold and Land have a global position) or ``gps``
  (SIH's airframe as shipped: GNSS, barometer, magnetometer). With ``forward_vision`` the rig
  itself sends the mocap poses to PX4 as VISION_POSITION_ESTIMATE (for flights without a
  companion);
- zenoh queryables ``sitl/<subject>/fault`` (:mod:`sitl.faults`), ``sitl/<subject>/state``
  (truth state, PX4 status, payload) and ``sitl/<subject>/payload`` (``{"action":
  "release"}`` or ``{"action": "attach", "mass_kg": m}``).
"""

from __future__ import annotations

import json
import logging
import math
import random
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

import zenoh

from companion.wire.frames import pose_to_ned
from companion.wire.pose import Pose
from companion.wire.session import open_session
from sitl.faults import FaultInjector, dump_reply
from sitl.mocap_publisher import MocapPublisher
from sitl.px4sih.launcher import Px4Process
from sitl.px4sih.links import MSG_ID_HIL_STATE_QUATERNION, ApiProxy, GroundLink
from sitl.px4sih.truth import GeoReference, TruthSample
from sitl.realtime import EventLog

__all__ = ["Estimator", "Px4SihRig", "RigConfig", "estimator_params"]

_log = logging.getLogger(__name__)

Estimator = Literal["vision", "gps"]

MAV_CMD_DO_SET_SERVO = 183
MAV_CMD_DO_SET_ACTUATOR = 187
MAV_CMD_DO_GRIPPER = 211
GRIPPER_ACTION_RELEASE = 0


def estimator_params(estimator: Estimator) -> dict[str, float | int]:
    """PX4 parameters of the estimator setting (see the module docstring)."""
    if estimator == "gps":
        return {}
    return {
        "EKF2_EV_CTRL": 11,  # bits 0 horizontal position, 1 vertical position, 3 yaw
        "EKF2_HGT_REF": 3,  # height reference: vision
        "EKF2_GPS_CTRL": 0,
        "EKF2_BARO_CTRL": 0,
        "EKF2_MAG_TYPE": 5,  # no magnetometer
        "EKF2_EVP_NOISE": 0.02,  # m: a mocap system, not a VIO camera
        "EKF2_EVA_NOISE": 0.05,  # rad
    }


@dataclass(slots=True)
class RigConfig:
    """Options of the rig (``python -m sitl.px4sih --help`` gives each one's meaning)."""

    sitl_dir: Path
    rootfs: Path
    instance: int = 0
    api_port: int = 14540
    gcs_port: int | None = None
    zenoh_listen: str = "tcp/127.0.0.1:7447"
    subject: str = "drone1"
    vehicle_mass_kg: float = 1.0
    payload_kg: float = 0.0
    estimator: Estimator = "vision"
    params: dict[str, float | int] = field(default_factory=dict)
    truth_rate_hz: float = 250.0
    mocap_rate_hz: float = 100.0
    mocap_noise_m: float = 0.0005
    mocap_latency_s: float = 0.0
    release_delay_s: float = 0.0
    release_servo: int = 9
    release_pwm_min: int = 1500
    forward_vision: bool = False
    ulog: bool = False
    seed: int = 0
    events: Path | None = None
    truth_log: Path | None = None

    def px4_params(self) -> dict[str, float | int]:
        """Every parameter PX4 is started with."""
        out: dict[str, float | int] = {"SIH_MASS": self.vehicle_mass_kg + self.payload_kg}
        if not self.ulog:
            out["SDLOG_MODE"] = -1
        out.update(estimator_params(self.estimator))
        out.update(self.params)
        return out


class Px4SihRig:
    """The rig (module docstring): ``start()``, then ``close()`` (always, also on failure)."""

    def __init__(self, config: RigConfig) -> None:
        self.cfg = config
        self.faults = FaultInjector(seed=config.seed)
        self.events = EventLog(config.events)
        self.px4 = Px4Process(
            sitl_dir=config.sitl_dir,
            rootfs=config.rootfs,
            instance=config.instance,
            params=config.px4_params(),
        )
        self.ground = GroundLink(
            px4_port=self.px4.gcs_port,
            px4_sysid=self.px4.sysid,
            client_port=config.gcs_port,
            on_message=self._on_gcs,
        )
        self.proxy = ApiProxy(
            px4_port=self.px4.api_port,
            client_port=config.api_port,
            faults=self.faults,
            on_command=self._on_command,
        )
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._truth: deque[TruthSample] = deque(maxlen=2000)
        self._ref: GeoReference | None = None
        self._rng = random.Random(config.seed)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._mocap: MocapPublisher | None = None
        self._queryables: list[Any] = []
        self._truth_fh: IO[str] | None = None
        self.sih_mass_kg = config.vehicle_mass_kg + config.payload_kg
        self.payload_kg = config.payload_kg
        self.release_command_s: float | None = None
        self.released_s: float | None = None
        self.commands: list[dict[str, Any]] = []
        self.poses_published = 0
        self.repeats_skipped = 0

    # ---------------------------------------------------------------- lifecycle
    def now_s(self) -> float:
        """Seconds since the rig was created (the events' ``t_s``)."""
        return time.monotonic() - self._t0

    def event(self, kind: str, **fields: Any) -> None:
        self.events.sim_time_s = self.now_s()
        self.events.write("px4sih", {"kind": kind, **fields})

    def start(self, *, timeout_s: float = 60.0) -> None:
        """Start PX4 and everything around it; returns once ground truth flows."""
        cfg = self.cfg
        if cfg.truth_log is not None:
            self._truth_fh = cfg.truth_log.open("w", encoding="utf-8")
        self.event("start", params=cfg.px4_params(), estimator=cfg.estimator)
        self.px4.start(timeout_s=timeout_s)
        self.ground.start()
        lat0 = self.ground.param_get("SIH_LOC_LAT0", timeout_s=10.0)
        lon0 = self.ground.param_get("SIH_LOC_LON0")
        h0 = self.ground.param_get("SIH_LOC_H0")
        self._ref = GeoReference(lat_deg=lat0, lon_deg=lon0, alt_m=h0)
        mass = self.ground.param_get("SIH_MASS")
        if abs(mass - self.sih_mass_kg) > 1e-4:
            raise RuntimeError(f"PX4 runs SIH_MASS {mass} kg, expected {self.sih_mass_kg} kg")
        result = self.ground.set_message_interval(MSG_ID_HIL_STATE_QUATERNION, cfg.truth_rate_hz)
        if result != 0:
            raise RuntimeError(f"PX4 refused the HIL_STATE_QUATERNION rate (result {result})")
        deadline = time.monotonic() + 10.0
        while self.ground.truth_count < 50:
            if time.monotonic() > deadline:
                raise RuntimeError("no ground truth (HIL_STATE_QUATERNION) from PX4")
            time.sleep(0.05)
        if cfg.estimator == "vision":
            self._set_origin()
        self.proxy.start()
        self._session = open_session(listen=[cfg.zenoh_listen])
        self._mocap = MocapPublisher(session=self._session, subject=cfg.subject, faults=self.faults)
        base = f"sitl/{cfg.subject}"
        self._queryables = [
            self._session.declare_queryable(f"{base}/fault", self._on_fault),
            self._session.declare_queryable(f"{base}/state", self._on_state),
            self._session.declare_queryable(f"{base}/payload", self._on_payload),
        ]
        self._spawn("px4sih-mocap", self._mocap_loop)
        if cfg.estimator == "vision":
            self._spawn("px4sih-origin", self._origin_loop)
        self.event("ready", origin=asdict(self._ref), truth_rate_hz=self.truth_rate_hz())

    def _spawn(self, name: str, target: Any) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def close(self) -> None:
        """Stop the threads, the links, zenoh and PX4 (in reverse order of start)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        for q in self._queryables:
            q.undeclare()
        if self._mocap is not None:
            self._mocap.close()
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
        self.proxy.close()
        self.ground.close()
        status = self.px4.stop()
        self.event(
            "stop",
            px4_exit=status,
            poses_published=self.poses_published,
            repeats_skipped=self.repeats_skipped,
            api=vars(self.proxy.counters),
            ground=vars(self.ground.counters),
        )
        self.events.close()
        if self._truth_fh is not None:
            self._truth_fh.close()

    # ---------------------------------------------------------------- ground truth
    def _on_gcs(self, msg: Any, t_mono: float) -> None:
        if msg.get_type() != "HIL_STATE_QUATERNION" or self._ref is None:
            return
        t_us = time.time_ns() // 1000
        sample = TruthSample.from_hil_state(msg, self._ref, t_us=t_us, t_mono_s=t_mono)
        with self._lock:
            self._truth.append(sample)
        if self._truth_fh is not None:
            rec = {"t_s": round(t_mono - self._t0, 6), **sample.to_json()}
            self._truth_fh.write(json.dumps(rec, separators=(",", ":")) + "\n")

    def latest_truth(self, *, older_than_s: float = 0.0) -> TruthSample | None:
        """The newest truth sample that arrived at least ``older_than_s`` (s) ago."""
        cutoff = time.monotonic() - older_than_s
        with self._lock:
            for sample in reversed(self._truth):
                if sample.t_mono_s <= cutoff:
                    return sample
        return None

    def truth_rate_hz(self) -> float:
        """Ground-truth samples per second over the last second."""
        now = time.monotonic()
        with self._lock:
            return float(sum(1 for s in self._truth if now - s.t_mono_s <= 1.0))

    def px4_ready(self) -> bool:
        """PX4's pre-arm checks pass and it reports a local position (fresh, < 1 s)."""
        now = time.monotonic()
        g = self.ground
        fresh = now - g.local_position_mono_s < 1.0 and now - g.heartbeat_mono_s < 2.0
        return g.prearm_ok and fresh

    # ---------------------------------------------------------------- mocap
    def _mocap_loop(self) -> None:
        cfg = self.cfg
        period_s = 1.0 / cfg.mocap_rate_hz
        seq = 0
        next_s = time.monotonic()
        last_t_us = -1
        while not self._stop.is_set():
            next_s += period_s
            delay = next_s - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            else:
                next_s = time.monotonic()  # late: do not burst to catch up
            sample = self.latest_truth(older_than_s=cfg.mocap_latency_s)
            if sample is None or self._mocap is None:
                continue
            if sample.t_us == last_t_us:  # no new truth since the last frame: skip, as a
                self.repeats_skipped += 1  # mocap system never sends one frame twice
                continue
            last_t_us = sample.t_us
            n = cfg.mocap_noise_m
            pose = Pose(
                seq=seq,
                t_us=sample.t_us,
                x_m=sample.x_m + self._rng.gauss(0.0, n),
                y_m=sample.y_m + self._rng.gauss(0.0, n),
                z_m=sample.z_m + self._rng.gauss(0.0, n),
                qw=sample.qw,
                qx=sample.qx,
                qy=sample.qy,
                qz=sample.qz,
            )
            seq += 1
            now = time.monotonic()
            before = self._mocap.published
            self._mocap.publish([pose], now_s=now)
            self.poses_published = self._mocap.published
            if cfg.forward_vision and self._mocap.published > before:
                self._send_vision(pose)

    def _send_vision(self, pose: Pose) -> None:
        n, e, d, roll, pitch, yaw = pose_to_ned(pose)
        cov = [math.nan] + [0.0] * 20  # unknown: PX4 takes EKF2_EVP_NOISE / EKF2_EVA_NOISE
        self.ground.send(
            "vision_position_estimate_send", pose.t_us, n, e, d, roll, pitch, yaw, cov, 0
        )

    def _set_origin(self) -> None:
        # SIH's latitude and longitude, but altitude 0 m: with vision as its height reference
        # EKF2 put its local z the origin's altitude below the vision frame (SIH_LOC_H0,
        # 489.4 m, measured: LOCAL_POSITION_NED z = 489.4 m on the ground), so a position
        # setpoint in the mocap frame sent the vehicle up at MPC_Z_VEL_MAX_UP.
        ref = self._ref
        assert ref is not None
        self.ground.send(
            "set_gps_global_origin_send",
            self.px4.sysid,
            round(ref.lat_deg * 1e7),
            round(ref.lon_deg * 1e7),
            0,  # mm: see _set_origin's comment
            time.time_ns() // 1000,
        )

    def _origin_loop(self) -> None:
        # Resent every second until PX4 streams GPS_GLOBAL_ORIGIN (it has one), then never
        # again: EKF2 takes every SET_GPS_GLOBAL_ORIGIN as a new NED origin, also in flight.
        while not self.ground.origin_reported:
            if self._stop.wait(1.0):
                return
            if not self.ground.origin_reported:
                self._set_origin()
        self.event("origin_set")

    # ---------------------------------------------------------------- payload
    def is_release(self, msg: Any) -> bool:
        """Whether a COMMAND_LONG / COMMAND_INT releases the payload (module docstring)."""
        cmd = int(msg.command)
        if cmd == MAV_CMD_DO_GRIPPER:
            return round(float(msg.param2)) == GRIPPER_ACTION_RELEASE
        if cmd == MAV_CMD_DO_SET_SERVO:
            servo, pwm = round(float(msg.param1)), float(msg.param2)
            return servo == self.cfg.release_servo and pwm >= self.cfg.release_pwm_min
        if cmd == MAV_CMD_DO_SET_ACTUATOR:
            values = [msg.param1, msg.param2, msg.param3, msg.param4]
            if msg.get_type() == "COMMAND_LONG":
                values += [msg.param5, msg.param6]
            return any(math.isfinite(v) and v > 0.5 for v in values)
        return False

    def _on_command(self, msg: Any, t_mono: float) -> None:
        record = {"command": int(msg.command), "type": msg.get_type(),
                  "t_s": round(t_mono - self._t0, 6)}  # fmt: skip
        if len(self.commands) < 1000:
            self.commands.append(record)
        if not self.is_release(msg):
            return
        with self._lock:
            if self.release_command_s is not None or self.payload_kg <= 0.0:
                return  # a resend of the same command, or nothing hooked
            self.release_command_s = t_mono - self._t0
        self.event("release_command", command=int(msg.command), delay_s=self.cfg.release_delay_s)
        self._spawn("px4sih-release", self._release_after_delay)

    def _release_after_delay(self) -> None:
        if self._stop.wait(self.cfg.release_delay_s):
            return
        self.release()

    def release(self) -> float:
        """Drop the payload now (SIH_MASS = vehicle mass); the rig time of the change, s."""
        mass = self.cfg.vehicle_mass_kg
        t_set = self.now_s()
        echoed = self.ground.param_set("SIH_MASS", mass)
        with self._lock:
            self.sih_mass_kg = echoed
            self.released_s = t_set
            if self.release_command_s is None:
                self.release_command_s = t_set
            dropped, self.payload_kg = self.payload_kg, 0.0
        self.event("released", sih_mass_kg=echoed, payload_kg=dropped,
                   confirmed_after_s=round(self.now_s() - t_set, 4))  # fmt: skip
        _log.info("payload %.3f kg released: SIH_MASS %.3f kg", dropped, echoed)
        return t_set

    def attach(self, mass_kg: float) -> None:
        """Hook a payload of ``mass_kg`` (kg): SIH_MASS = vehicle mass + it."""
        echoed = self.ground.param_set("SIH_MASS", self.cfg.vehicle_mass_kg + mass_kg)
        with self._lock:
            self.sih_mass_kg = echoed
            self.payload_kg = mass_kg
            self.release_command_s = None
            self.released_s = None
        self.event("attached", sih_mass_kg=echoed, payload_kg=mass_kg)

    # ---------------------------------------------------------------- zenoh services
    def state(self) -> dict[str, Any]:
        """The truth state and the rig's status as one JSON-able object."""
        sample = self.latest_truth()
        g = self.ground
        out: dict[str, Any] = {} if sample is None else sample.to_json()
        out.update(
            sim_time_s=round(self.now_s(), 6),
            active_faults=self.faults.active(now_s=time.monotonic()),
            sih_mass_kg=self.sih_mass_kg,
            payload_kg=self.payload_kg,
            release_command_s=self.release_command_s,
            released_s=self.released_s,
            px4_ready=self.px4_ready(),
            px4_prearm_ok=g.prearm_ok,
            px4_armed=g.armed,
            px4_custom_mode=g.custom_mode,
            px4_local_z_ned_m=g.local_position_z_ned_m,
            px4_alive=self.px4.alive(),
            truth_rate_hz=self.truth_rate_hz(),
            poses_published=self.poses_published,
            repeats_skipped=self.repeats_skipped,
            # what the client (the daemon) commanded on the API link: {command, type, t_s}
            api_commands=list(self.commands[-100:]),
        )
        return out

    def _on_fault(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else None
            reply = self.faults.apply_json(payload, now_s=time.monotonic())
            self.event("fault_request", reply=reply)
            query.reply(query.key_expr, dump_reply(reply))
        except Exception:
            _log.exception("fault query failed")

    def _on_state(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, json.dumps(self.state(), separators=(",", ":")))
        except Exception:
            _log.exception("state query failed")

    def _on_payload(self, query: zenoh.Query) -> None:
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b"{}"
            req = json.loads(raw or b"{}")
            action = req.get("action")
            if action == "release":
                reply: dict[str, Any] = {"accepted": True, "released_s": self.release()}
            elif action == "attach" and float(req.get("mass_kg", -1.0)) >= 0.0:
                self.attach(float(req["mass_kg"]))
                reply = {"accepted": True, "sih_mass_kg": self.sih_mass_kg}
            else:
                reply = {"accepted": False, "error": 'send {"action": "release"} or '
                         '{"action": "attach", "mass_kg": M}'}  # fmt: skip
            query.reply(query.key_expr, dump_reply(reply))
        except Exception as exc:
            _log.exception("payload query failed")
            query.reply(query.key_expr, dump_reply({"accepted": False, "error": str(exc)}))
