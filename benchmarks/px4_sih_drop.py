"""No-companion payload drop on PX4 v1.16 SIH: PX4 in Hold, ``SIH_MASS`` stepped down in flight.

Starts one PX4 SITL instance (SIH quadx, headless, a fresh rootfs under /tmp), talks to it over
its API link with pymavlink (instance ``i``: PX4 sends to UDP 127.0.0.1:14540+i), arms, takes
off to ``MIS_TAKEOFF_ALT`` (1 m), hovers in Hold, then emulates the release by a PARAM_SET of
``SIH_MASS`` from ``1.0 + m`` to 1.0 kg. Ground truth comes from HIL_STATE_QUATERNION (SIH's
own state, raised to ~100 Hz with SET_MESSAGE_INTERVAL), PX4's estimate from
LOCAL_POSITION_NED. PX4 is always stopped (SIGTERM, then SIGKILL of its process group) before
the function returns.

With ``vision=True`` PX4 flies as in a mocap lab: EKF2 fuses VISION_POSITION_ESTIMATE (vision
height reference, no GPS, baro or magnetometer; EKF2_EVP_NOISE 0.02 m) that this script sends
from every ground-truth sample (SIH's state converted to local NED around the first sample,
stamped with SIH's time), and the EKF's global origin is set to SIH's origin so Hold works.

Times are the host's monotonic clock at reception (s); heights are metres up from the first
ground-truth sample.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import mavutil

__all__ = ["Px4DropTrace", "px4_build_dir", "run_px4_drop"]

_HIL_STATE_QUATERNION = 115
_LOCAL_POSITION_NED = 32
_ATTITUDE_TARGET = 83
_EARTH_RADIUS_M = 6371000.0
_VISION_PARAMS = {
    "EKF2_EV_CTRL": "11", "EKF2_HGT_REF": "3", "EKF2_GPS_CTRL": "0", "EKF2_BARO_CTRL": "0",
    "EKF2_MAG_TYPE": "5", "EKF2_EVP_NOISE": "0.02", "EKF2_EVA_NOISE": "0.05",
}
_SIH_ORIGIN = (47.397742, 8.545594, 489.4)  # SIH_LOC_LAT0, SIH_LOC_LON0 (deg), SIH_LOC_H0 (m)


@dataclass(slots=True)
class Px4DropTrace:
    """Recorded flight: truth and estimate samples, release time (s), ground offset (m)."""

    mass_kg: float
    t_truth_s: list[float] = field(default_factory=list)
    h_truth_m: list[float] = field(default_factory=list)
    t_est_s: list[float] = field(default_factory=list)
    h_est_m: list[float] = field(default_factory=list)
    t_thr_s: list[float] = field(default_factory=list)
    thrust_norm: list[float] = field(default_factory=list)
    t_release_s: float = math.nan
    ground_offset_m: float = math.nan  # estimate − truth on the ground before take-off, m


def px4_build_dir(px4_dir: Path) -> Path:
    """The PX4 SITL build directory (holding ``bin/px4``): ``px4_dir`` itself (what
    ``PX4_SITL_DIR`` names for the PX4 rig) or its ``build/px4_sitl_default``."""
    for cand in (px4_dir, px4_dir / "build" / "px4_sitl_default"):
        if (cand / "bin" / "px4").is_file():
            return cand
    raise FileNotFoundError(f"{px4_dir}: no bin/px4 here or in build/px4_sitl_default")


def _start_px4(px4_dir: Path, rootfs: Path, instance: int, mass_kg: float,
               log_path: Path, vision: bool) -> subprocess.Popen[bytes]:
    build = px4_build_dir(px4_dir)
    env = dict(os.environ)
    env.update({
        "PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim",
        "PX4_SIM_MODEL": "sihsim_quadx", "HEADLESS": "1",
        "PX4_PARAM_SIH_MASS": f"{1.0 + mass_kg:.4f}",
        "PX4_PARAM_MIS_TAKEOFF_ALT": "1.0",
    })
    if vision:
        env.update({f"PX4_PARAM_{k}": v for k, v in _VISION_PARAMS.items()})
    log = log_path.open("wb")
    return subprocess.Popen(
        [str(build / "bin" / "px4"), "-d", str(build / "etc"), "-w", str(rootfs),
         "-i", str(instance)],
        cwd=rootfs, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        start_new_session=True)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5.0)


def _send_vision(conn: Any, m: Any, lat0_deg: float, lon0_deg: float, alt0_m: float) -> None:
    """VISION_POSITION_ESTIMATE (local NED, m; Euler rad) from one HIL_STATE_QUATERNION."""
    north = math.radians(m.lat * 1e-7 - lat0_deg) * _EARTH_RADIUS_M
    east = (math.radians(m.lon * 1e-7 - lon0_deg) * _EARTH_RADIUS_M
            * math.cos(math.radians(lat0_deg)))
    down = -(m.alt * 1e-3 - alt0_m)
    w, x, y, z = m.attitude_quaternion
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    cov = [math.nan] + [0.0] * 20
    conn.mav.vision_position_estimate_send(m.time_usec, north, east, down, roll, pitch, yaw,
                                           cov, 0)


def run_px4_drop(px4_dir: Path, mass_kg: float, *, instance: int = 1, ground_s: float = 45.0,
                 settle_s: float = 20.0, record_s: float = 8.0,
                 keep_dir: Path | None = None, vision: bool = False) -> Px4DropTrace:
    """Fly one drop of ``mass_kg`` on PX4 SIH and return the recorded trace."""
    rootfs = Path(tempfile.mkdtemp(prefix=f"px4sih-cal-i{instance}-"))
    log_path = (keep_dir or rootfs) / f"px4-{mass_kg:.3f}.log"
    proc = _start_px4(px4_dir, rootfs, instance, mass_kg, log_path, vision)
    tr = Px4DropTrace(mass_kg=mass_kg)
    try:
        _fly(tr, instance=instance, proc=proc, ground_s=ground_s, settle_s=settle_s,
             record_s=record_s, vision=vision)
    finally:
        _stop(proc)
        shutil.rmtree(rootfs, ignore_errors=True)
    return tr


def _fly(tr: Px4DropTrace, *, instance: int, proc: subprocess.Popen[bytes], ground_s: float,
         settle_s: float, record_s: float, vision: bool) -> None:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}",
                                      source_system=245, source_component=191)
    try:
        hb = conn.wait_heartbeat(timeout=60)
        if hb is None:
            raise RuntimeError("no heartbeat from PX4")
        sysid, compid = conn.target_system, conn.target_component
        for msg_id in (_HIL_STATE_QUATERNION, _LOCAL_POSITION_NED, _ATTITUDE_TARGET):
            conn.mav.command_long_send(sysid, compid, 511, 0, msg_id, 10000, 0, 0, 0, 0, 0)
        alt0: float | None = None
        lat0 = lon0 = 0.0
        acks: list[tuple[int, int]] = []
        next_origin_s = 0.0

        def pump(until_s: float) -> None:
            nonlocal alt0, lat0, lon0, next_origin_s
            while time.monotonic() < until_s:
                if vision and time.monotonic() >= next_origin_s:
                    next_origin_s = time.monotonic() + 1.0
                    conn.mav.set_gps_global_origin_send(
                        sysid, round(_SIH_ORIGIN[0] * 1e7), round(_SIH_ORIGIN[1] * 1e7),
                        round(_SIH_ORIGIN[2] * 1e3), 0)
                if proc.poll() is not None:
                    raise RuntimeError(f"PX4 exited with {proc.returncode}")
                m = conn.recv_match(blocking=True, timeout=0.05)
                if m is None:
                    continue
                t = time.monotonic()
                kind = m.get_type()
                if kind == "HIL_STATE_QUATERNION":
                    alt = m.alt * 1e-3
                    if alt0 is None:
                        alt0, lat0, lon0 = alt, m.lat * 1e-7, m.lon * 1e-7
                    tr.t_truth_s.append(t)
                    tr.h_truth_m.append(alt - alt0)
                    if vision:
                        _send_vision(conn, m, lat0, lon0, alt0)
                elif kind == "LOCAL_POSITION_NED":
                    tr.t_est_s.append(t)
                    tr.h_est_m.append(-m.z)
                elif kind == "COMMAND_ACK":
                    acks.append((int(m.command), int(m.result)))
                elif kind == "ATTITUDE_TARGET":
                    tr.t_thr_s.append(t)
                    tr.thrust_norm.append(m.thrust)

        def command(cmd: int, params: list[float], timeout_s: float = 2.0) -> int | None:
            acks.clear()
            conn.mav.command_long_send(sysid, compid, cmd, 0, *params)
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                pump(time.monotonic() + 0.05)
                for c, result in acks:
                    if c == cmd:
                        return result
            return None

        # let EKF2 settle on the ground (GPS height fusion starts late), then arm
        deadline = time.monotonic() + ground_s + 60.0
        pump(time.monotonic() + ground_s)
        if tr.h_est_m and tr.h_truth_m:
            tr.ground_offset_m = tr.h_est_m[-1] - tr.h_truth_m[-1]
        while True:
            if command(400, [1, 0, 0, 0, 0, 0, 0]) == 0:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("PX4 never accepted arming")
            pump(time.monotonic() + 2.0)
        if tr.h_est_m and tr.h_truth_m:
            tr.ground_offset_m = tr.h_est_m[-1] - tr.h_truth_m[-1]
        nan = math.nan
        if command(22, [nan, 0, 0, nan, nan, nan, nan]) != 0:
            raise RuntimeError("PX4 refused the take-off")
        pump(time.monotonic() + settle_s)
        conn.mav.param_set_send(sysid, compid, b"SIH_MASS", 1.0,
                                mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        tr.t_release_s = time.monotonic()
        pump(tr.t_release_s + record_s)
        command(21, [0, 0, 0, nan, nan, nan, nan])  # land (PX4 is stopped right after anyway)
    finally:
        conn.close()
