"""``companion bench [--json FILE]``: the daemon's hot path, measured over real sockets, next to
the minimal loop it is judged against.

This process is the vehicle side of the bench: it publishes 100 Hz mocap poses on zenoh
(subject ``bench``, its own listen port) and stands in for the autopilot with a pymavlink
endpoint (PX4 HEARTBEATs, already armed and in the air, ACKs every command, answers
MPC_THR_HOVER, a 5 Hz LOCAL_POSITION_NED). Against that stand-in, in one run:

1. **daemon**: ``companion run`` in its own process with a config pointing at the bench (MCAP
   logging on); ``mission takeoff --take-control`` (the stand-in is already in HOLD in the
   air, a mode the daemon did not command, so it only enters offboard); measured for
   ``--duration-s``; stopped with SIGTERM.
2. **baseline**: :mod:`companion.bench.minimal_loop` (zenoh subscriber → one pymavlink
   SET_ATTITUDE_TARGET per pose, nothing else) on the same MAVLink port, measured for the same
   time (skip with ``--no-baseline``).

For each, over the measurement window:

* end-to-end latency, pose published → the SET_ATTITUDE_TARGET it causes arriving at the
  stand-in (same host, one ``perf_counter`` clock): the first new setpoint after each pose and
  before the next one; p50, p99, max. MAVSDK's own 20 Hz re-sends of the last setpoint are
  recognised by their unchanged contents and ignored;
* the process's **own** time, pose received → send call returned, from times the process took
  itself (``CLOCK_MONOTONIC``, the same clock): the daemon's zenoh-callback time is the ``t_s``
  of its ``/pose`` log records and the send times come from
  :data:`~companion.daemon.vehicle_link.SEND_TRACE_ENV`; the baseline writes both. The rest of
  the end-to-end figure is ``in`` (publish → callback: zenoh) and ``out`` (send returned →
  parsed at the stand-in: UDP, MAVSDK's sender thread, the stand-in's own wake-up);
* jitter of the setpoint stream (standard deviation and p99 of |Δt − 10 ms|);
* CPU (% of one core) and RSS (MB) via psutil; for the daemon also per-thread CPU from
  ``/proc/<pid>/task/*/stat`` grouped by thread name (the main thread is ``main``);
* the bench process's own CPU (publisher + stand-in share the two cores with the process
  measured), the machine's CPU use and load average.

Ratios are daemon / baseline. Targets: CPU ≤ 1.5 × baseline, RSS ≤ 80 MB, end-to-end p99 ≤ 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from companion.daemon.vehicle_link import SEND_TRACE_ENV
from companion.wire.pose import Pose, encode_pose
from companion.wire.session import open_session

__all__ = [
    "add_arguments",
    "format_table",
    "match_first",
    "run",
    "run_bench",
    "thread_cpu_s",
    "threads_breakdown",
]

_RATE_HZ = 100.0
_KEY = "vicon/bench/pose"
TARGETS = {"cpu_ratio": 1.5, "rss_mb": 80.0, "latency_p99_ms": 1.0}

FloatArray = npt.NDArray[np.float64]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--duration-s", type=float, default=20.0, help="measurement time, s")
    parser.add_argument(
        "--no-baseline", action="store_true", help="measure the daemon only (no minimal loop)"
    )
    parser.add_argument(
        "--daemon-toml",
        default="",
        help=r"TOML appended to the daemon's bench config (\n: a line break)",
    )


def _free_port(kind: int) -> int:
    import socket

    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def match_first(
    causes: FloatArray, effects: FloatArray
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """For each cause but the last, the first effect at or after it and before the next cause.

    Both arrays sorted (seconds). Returns ``(indices of the matched causes, delays s)``.

    >>> idx, d = match_first(np.array([0.0, 1.0, 2.0]), np.array([0.25, 2.5, 2.75]))
    >>> idx.tolist(), d.tolist()
    ([0], [0.25])
    """
    idx = np.searchsorted(effects, causes, side="left")
    k = np.arange(len(causes) - 1)
    i = idx[:-1]
    ok = i < len(effects)
    k, i = k[ok], i[ok]
    ok = effects[i] < causes[k + 1]
    return k[ok].astype(np.int64), effects[i[ok]] - causes[k[ok]]


def _pct(values_s: FloatArray) -> dict[str, float | None]:
    if len(values_s) == 0:
        return {"p50": None, "p99": None, "max": None}
    ms = values_s * 1e3
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(np.max(ms)),
    }


def thread_cpu_s(pid: int) -> dict[int, tuple[str, float]]:
    """``{tid: (name, user + system CPU s)}`` of every thread of ``pid`` (Linux ``/proc``);
    the main thread (``tid == pid``) is named ``main``."""
    tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    out: dict[int, tuple[str, float]] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        tid = int(task.name)
        # Fields 14 and 15 of proc(5) (utime, stime) are 11 and 12 after the comm.
        out[tid] = ("main" if tid == pid else name, (int(fields[11]) + int(fields[12])) * tick_s)
    return out


def threads_breakdown(
    before: dict[int, tuple[str, float]], after: dict[int, tuple[str, float]], window_s: float
) -> list[dict[str, Any]]:
    """Per thread name: number of threads, total and busiest thread's CPU (% of one core)."""
    groups: dict[str, list[float]] = defaultdict(list)
    for tid, (name, cpu_s) in after.items():
        groups[name].append(cpu_s - before.get(tid, (name, 0.0))[1])
    rows = [
        {
            "name": name,
            "threads": len(v),
            "cpu_percent": round(100.0 * sum(v) / window_s, 2),
            "busiest_percent": round(100.0 * max(v) / window_s, 2),
        }
        for name, v in groups.items()
    ]
    return sorted(rows, key=lambda r: -float(r["cpu_percent"]))


#: The stand-in's parameters: a PX4 v1.16 set up for a mocap lab (docs/deployment.md), so the
#: daemon's pre-flight checks pass; ``True``: INT32 (PX4 sends those byte-wise in the float).
_STANDIN_PARAMS: dict[str, tuple[float, bool]] = {
    "MPC_THR_HOVER": (0.5, False),
    "EKF2_EV_CTRL": (11, True),
    "EKF2_HGT_REF": (3, True),
    "COM_OF_LOSS_T": (1.0, False),
    "COM_OBL_RC_ACT": (5, True),
    "PD_GRIPPER_TYPE": (0, True),
    "PD_GRIPPER_TO": (1.0, False),
}


@dataclass
class _StandIn:
    """pymavlink stand-in autopilot: heartbeats, command ACKs, param answers, setpoint times."""

    port: int
    custom_mode: int = (4 << 16) | (3 << 24)  # PX4 auto.loiter (hold)
    #: (arrival time s, False if a re-send: the contents equal the previous setpoint's).
    arrivals: list[tuple[float, bool]] = field(default_factory=list)
    #: Flag re-sends (the daemon's MAVSDK); off for a sender whose setpoints never change.
    detect_resends: bool = True
    stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        from pymavlink import mavutil

        self.m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.port}", source_system=1, source_component=1
        )

    def run(self) -> None:
        mav = self.m.mav
        next_hb = 0.0
        last: tuple[float, ...] = ()
        while not self.stop.is_set():
            now = time.perf_counter()
            if now >= next_hb:
                mav.heartbeat_send(2, 12, 1 | 128, self.custom_mode, 4)
                mav.extended_sys_state_send(0, 2)
                mav.local_position_ned_send(0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
                next_hb = now + 0.2
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                t = time.perf_counter()
                contents = (float(msg.thrust), *map(float, msg.q))
                self.arrivals.append((t, contents != last or not self.detect_resends))
                last = contents
            elif kind == "COMMAND_LONG":
                if int(msg.command) == 176:
                    self.custom_mode = int(msg.param2) << 16
                mav.command_ack_send(msg.command, 0)
            elif kind == "PARAM_REQUEST_READ":
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                name = name.rstrip("\x00")
                if name in _STANDIN_PARAMS:
                    value, is_int = _STANDIN_PARAMS[name]
                    index = list(_STANDIN_PARAMS).index(name)
                    if is_int:
                        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                        mav.param_value_send(name.encode(), wire, 6, len(_STANDIN_PARAMS), index)
                    else:
                        mav.param_value_send(name.encode(), value, 9, len(_STANDIN_PARAMS), index)


class _PoseStream:
    """Publishes 100 Hz poses on a thread; remembers ``(seq, publish time)``."""

    def __init__(self, session: Any) -> None:
        self._pub = session.declare_publisher(_KEY)
        self.published: list[tuple[int, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="publisher", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq, t_next = 0, time.perf_counter()
        rng = np.random.default_rng(0)
        while not self._stop.is_set():
            t_next += 1.0 / _RATE_HZ
            time.sleep(max(0.0, t_next - time.perf_counter()))
            seq += 1
            z = 1.0 + float(rng.normal(0.0, 0.0005))
            payload = encode_pose(
                Pose(seq=seq, t_us=time.time_ns() // 1000, x_m=0.0, y_m=0.0, z_m=z)
            )
            self.published.append((seq, time.perf_counter()))
            self._pub.put(payload)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self._pub.undeclare()


@dataclass
class _Window:
    """What one measurement window saw; the times are perf_counter seconds."""

    t0: float
    t1: float
    cpu_percent: float
    rss_mb: float
    bench_cpu_percent: float
    system_cpu_percent: float
    load_1min: float
    published: list[tuple[int, float]]
    arrivals: list[tuple[float, bool]]
    threads: list[dict[str, Any]] | None = None


def _measure(
    pid: int, duration_s: float, stream: _PoseStream, standin: _StandIn, *, per_thread: bool
) -> _Window:
    import psutil

    proc, me = psutil.Process(pid), psutil.Process()
    load_1min = os.getloadavg()[0]
    proc.cpu_percent(None)
    me.cpu_percent(None)
    psutil.cpu_percent(None)
    threads0 = thread_cpu_s(pid) if per_thread else {}
    n_pub0, n_arr0 = len(stream.published), len(standin.arrivals)
    t0 = time.perf_counter()
    time.sleep(duration_s)
    t1 = time.perf_counter()
    threads1 = thread_cpu_s(pid) if per_thread else {}
    return _Window(
        t0=t0,
        t1=t1,
        cpu_percent=proc.cpu_percent(None),
        rss_mb=proc.memory_info().rss / 1e6,
        bench_cpu_percent=me.cpu_percent(None),
        system_cpu_percent=psutil.cpu_percent(None) * (psutil.cpu_count() or 1),
        load_1min=load_1min,
        published=stream.published[n_pub0:],
        arrivals=standin.arrivals[n_arr0:],
        threads=threads_breakdown(threads0, threads1, t1 - t0) if per_thread else None,
    )


def _summary(w: _Window, rx: dict[int, float], sent: FloatArray) -> dict[str, Any]:
    """Latency split and resource figures of one window; ``rx``: seq → receipt time (s) in
    the measured process, ``sent``: its send-returned times (s), sorted."""
    seqs = np.array([s for s, _ in w.published], dtype=np.int64)
    pubs = np.array([t for _, t in w.published])
    arr_all = np.array([t for t, _ in w.arrivals])
    arrs = np.array([t for t, new in w.arrivals if new])
    k, e2e = match_first(pubs, arrs)
    resp = pubs[k] + e2e  # the matched arrivals
    dev_ms = np.abs(np.diff(resp) * 1e3 - 1e3 / _RATE_HZ)
    rx_t = np.array([rx.get(int(s), np.nan) for s in seqs])
    have_rx = np.isfinite(rx_t)
    rx_sorted = np.sort(rx_t[have_rx])
    k_own, own = match_first(rx_sorted, sent)
    t_sent_own = rx_sorted[k_own] + own
    _, out = match_first(t_sent_own, arrs)
    return {
        "poses_published": len(pubs),
        "poses_received": int(have_rx.sum()),
        "setpoints_arrived": len(arr_all),
        "setpoints_resent": int(len(arr_all) - len(arrs)),
        "setpoints_matched": len(e2e),
        "latency_ms": _pct(e2e),
        "own_ms": _pct(own),
        "own_matched": len(own),
        "in_ms": _pct(rx_t[have_rx] - pubs[have_rx]),
        "out_ms": _pct(out),
        "setpoint_jitter_ms": {
            "std": float(np.std(np.diff(resp) * 1e3)) if len(resp) > 1 else None,
            "p99_abs_dev": float(np.percentile(dev_ms, 99)) if len(dev_ms) else None,
        },
        "cpu_percent": float(w.cpu_percent),
        "rss_mb": float(w.rss_mb),
        "bench_process_cpu_percent": float(w.bench_cpu_percent),
        "system_cpu_percent_of_one_core": float(w.system_cpu_percent),
        "load_1min_at_start": float(w.load_1min),
        **({"threads": w.threads} if w.threads is not None else {}),
    }


def _daemon_phase(
    tmp: Path,
    duration_s: float,
    stream: _PoseStream,
    standin: _StandIn,
    z_listen: str,
    extra_toml: str,
) -> dict[str, Any]:
    from companion.flightlog import read_flight_log

    mission_listen = f"tcp/127.0.0.1:{_free_port(1)}"
    cfg = tmp / "bench.toml"
    if "[auth]" not in extra_toml:  # a bench on loopback, as a developer runs it
        extra_toml = f"[auth]\nrequired = false\n{extra_toml}"
    cfg.write_text(
        f'[vehicle]\nname = "bench"\nmavlink_url = "udpin://127.0.0.1:{standin.port}"\n'
        f'[zenoh]\nconnect = ["{z_listen}"]\nlisten = ["{mission_listen}"]\n'
        f'[hover]\nsettle_s = 0.5\n[log]\ndirectory = "{tmp / "logs"}"\n{extra_toml}\n'
    )
    trace = tmp / "daemon-send.f64"
    env = {
        **os.environ,
        "PYTHONPATH": str(Path(__file__).resolve().parents[2]),
        SEND_TRACE_ENV: str(trace),
    }
    daemon = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=(tmp / "daemon-stderr.log").open("w"),
        text=True,
        env=env,
    )
    try:
        assert daemon.stdout is not None
        if "companion ready" not in daemon.stdout.readline():
            raise RuntimeError(f"daemon did not start; see {tmp / 'daemon-stderr.log'}")
        out = subprocess.run(
            [sys.executable, "-m", "mission", "takeoff", "1.0", "--take-control",
             "--vehicle", "bench", "--connect", mission_listen, "--json", "--timeout", "30"],
            capture_output=True, text=True, env=env, timeout=60,
        )  # fmt: skip
        if out.returncode != 0:
            raise RuntimeError(f"takeoff failed: {out.stdout} {out.stderr}")
        w = _measure(daemon.pid, duration_s, stream, standin, per_thread=True)
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=15)
    flog = read_flight_log(next((tmp / "logs").glob("flight-*.mcap")))
    rx = {int(m["seq"]): float(m["t_s"]) for _, m in flog.get("/pose", [])}
    sent = np.sort(np.fromfile(trace, dtype=np.float64)) if trace.exists() else np.zeros(0)
    return _summary(w, rx, sent)


def _baseline_phase(
    tmp: Path, duration_s: float, stream: _PoseStream, standin: _StandIn, z_listen: str
) -> dict[str, Any]:
    trace = tmp / "baseline.f64"
    standin.detect_resends = False  # the baseline sends the same level attitude every time
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.bench.minimal_loop", "--connect", z_listen,
         "--key", _KEY, "--mavlink", f"udpin:127.0.0.1:{standin.port}", "--trace", str(trace)],
        stdout=subprocess.PIPE,
        stderr=(tmp / "baseline-stderr.log").open("w"),
        text=True,
        env=env,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        if "baseline ready" not in proc.stdout.readline():
            raise RuntimeError(f"baseline did not start; see {tmp / 'baseline-stderr.log'}")
        time.sleep(1.0)  # as the daemon has flown for a while before its window
        w = _measure(proc.pid, duration_s, stream, standin, per_thread=False)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=15)
    rows = np.fromfile(trace, dtype=np.float64).reshape(-1, 3)
    rx = {int(s): float(t) for s, t in zip(rows[:, 0], rows[:, 1], strict=True)}
    return _summary(w, rx, np.sort(rows[:, 2]))


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else a / b


def run_bench(duration_s: float, *, baseline: bool = True, daemon_toml: str = "") -> dict[str, Any]:
    """Measure the daemon (and the baseline loop) for ``duration_s`` each; return the results.
    ``daemon_toml`` is appended to the daemon's config."""
    z_listen = f"tcp/127.0.0.1:{_free_port(1)}"
    tmp = Path(tempfile.mkdtemp(prefix="companion-bench-"))
    session = open_session(listen=[z_listen])
    standin = _StandIn(port=_free_port(2))
    t_stand = threading.Thread(target=standin.run, name="standin", daemon=True)
    t_stand.start()
    stream = _PoseStream(session)
    try:
        res: dict[str, Any] = {"duration_s": duration_s, "directory": str(tmp)}
        res["daemon"] = _daemon_phase(tmp, duration_s, stream, standin, z_listen, daemon_toml)
        if baseline:
            res["baseline"] = _baseline_phase(tmp, duration_s, stream, standin, z_listen)
    finally:
        stream.close()
        standin.stop.set()
        t_stand.join(timeout=2)
        session.close()  # type: ignore[no-untyped-call]  # zenoh stub
    d, b = res["daemon"], res.get("baseline")
    if b is not None:
        res["ratios"] = {
            "cpu": _ratio(d["cpu_percent"], b["cpu_percent"]),
            "rss": _ratio(d["rss_mb"], b["rss_mb"]),
            "latency_p50": _ratio(d["latency_ms"]["p50"], b["latency_ms"]["p50"]),
            "latency_p99": _ratio(d["latency_ms"]["p99"], b["latency_ms"]["p99"]),
        }
    res["targets"] = TARGETS
    return res


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def format_table(res: dict[str, Any]) -> str:
    """The results as a plain-text table: daemon, baseline and their ratio side by side."""
    d, b = res["daemon"], res.get("baseline") or {}
    rows: list[tuple[str, float | None, float | None]] = [
        ("CPU, % of one core", d["cpu_percent"], b.get("cpu_percent")),
        ("RSS, MB", d["rss_mb"], b.get("rss_mb")),
    ]
    for key, label in (
        ("latency_ms", "end to end"),
        ("own_ms", "own (rx → sent)"),
        ("in_ms", "in (pub → rx)"),
        ("out_ms", "out (sent → stand-in)"),
    ):
        for p in ("p50", "p99", "max"):
            rows.append((f"{label} {p}, ms", d[key][p], (b.get(key) or {}).get(p)))
    rows += [
        ("setpoint jitter std, ms", d["setpoint_jitter_ms"]["std"],
         (b.get("setpoint_jitter_ms") or {}).get("std")),
        ("bench process CPU, %", d["bench_process_cpu_percent"],
         b.get("bench_process_cpu_percent")),
        ("machine CPU, % of one core", d["system_cpu_percent_of_one_core"],
         b.get("system_cpu_percent_of_one_core")),
        ("load average (1 min) at start", d["load_1min_at_start"], b.get("load_1min_at_start")),
    ]  # fmt: skip
    lines = [f"{'':34}{'daemon':>10}{'baseline':>10}{'ratio':>8}"]
    for label, dv, bv in rows:
        lines.append(f"{label:34}{_fmt(dv):>10}{_fmt(bv):>10}{_fmt(_ratio(dv, bv)):>8}")
    lines.append(
        f"matched setpoints: daemon {d['setpoints_matched']}/{d['poses_published']} "
        f"({d['setpoints_resent']} MAVSDK re-sends ignored), baseline "
        f"{b.get('setpoints_matched', '-')}/{b.get('poses_published', '-')}"
    )
    lines.append("daemon threads (CPU % of one core over the window):")
    for t in d["threads"]:
        lines.append(
            f"  {t['name']:24}{t['threads']:>3} thread(s) {t['cpu_percent']:>7.2f}"
            f"  (busiest {t['busiest_percent']:.2f})"
        )
    lines.append(
        f"targets: CPU ≤ {TARGETS['cpu_ratio']}× baseline, RSS ≤ {TARGETS['rss_mb']:g} MB, "
        f"end-to-end p99 ≤ {TARGETS['latency_p99_ms']:g} ms"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    res = run_bench(
        args.duration_s,
        baseline=not args.no_baseline,
        daemon_toml=args.daemon_toml.encode().decode("unicode_escape"),
    )
    print(format_table(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    return 0
