"""``companion bench`` helpers: cause → effect matching, per-thread CPU from /proc, the table;
and (slow) one short bench run of the daemon and the baseline loop on loopback."""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.bench.hot_path import (
    format_table,
    match_first,
    run_bench,
    thread_cpu_s,
    threads_breakdown,
)


def test_match_first_takes_the_first_effect_before_the_next_cause() -> None:
    """Effects before the next cause match; a cause with none, and the last cause, do not."""
    causes = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    effects = np.array([0.1, 0.2, 2.5, 3.0, 4.1])
    idx, delay = match_first(causes, effects)
    assert idx.tolist() == [0, 2, 3]  # cause 1 has no effect before 2; 4 is last
    np.testing.assert_allclose(delay, [0.1, 0.5, 0.0], atol=1e-12)


def test_match_first_empty_effects() -> None:
    idx, delay = match_first(np.array([0.0, 1.0]), np.zeros(0))
    assert len(idx) == 0
    assert len(delay) == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux-only")
def test_thread_cpu_s_sees_a_busy_named_thread() -> None:
    """A thread that names itself and spins 0.3 s shows up under its name with ≈ 0.3 s."""
    ready, go, spun, leave = (threading.Event() for _ in range(4))
    tids: list[int] = []

    def spin() -> None:
        ctypes.CDLL(None).prctl(15, b"spinner", 0, 0, 0)  # PR_SET_NAME
        tids.append(threading.get_native_id())
        ready.set()
        go.wait()
        # 0.3 s of this thread's own CPU time (not wall time: a loaded machine shares it)
        t_end = time.thread_time() + 0.3
        while time.thread_time() < t_end:
            pass
        spun.set()
        leave.wait()  # stay alive until /proc has been read

    t = threading.Thread(target=spin)
    t.start()
    ready.wait()
    before = thread_cpu_s(os.getpid())
    go.set()
    assert spun.wait(10.0)
    after = thread_cpu_s(os.getpid())
    leave.set()
    t.join()
    assert after[os.getpid()][0] == "main"
    name, cpu_s = after[tids[0]]
    assert name == "spinner"
    assert 0.28 <= cpu_s - before[tids[0]][1] <= 0.4  # clock ticks are 10 ms
    rows = threads_breakdown(before, after, window_s=1.0)
    spinner = next(r for r in rows if r["name"] == "spinner")
    assert spinner["threads"] == 1
    assert 28.0 <= spinner["cpu_percent"] <= 40.0
    assert rows[0]["cpu_percent"] >= rows[-1]["cpu_percent"]  # busiest group first


def test_threads_breakdown_groups_by_name_and_counts_new_threads() -> None:
    """Threads of one name are summed; a thread that started in the window counts from 0."""
    before = {1: ("main", 1.0), 2: ("rx", 0.5), 3: ("rx", 0.5)}
    after = {1: ("main", 1.5), 2: ("rx", 0.6), 3: ("rx", 0.7), 4: ("rx", 0.1)}
    rows = {r["name"]: r for r in threads_breakdown(before, after, window_s=10.0)}
    assert rows["main"] == {"name": "main", "threads": 1, "cpu_percent": 5.0,
                            "busiest_percent": 5.0}  # fmt: skip
    assert rows["rx"]["threads"] == 3
    assert rows["rx"]["cpu_percent"] == pytest.approx(4.0)
    assert rows["rx"]["busiest_percent"] == pytest.approx(2.0)


@pytest.mark.slow
def test_bench_runs_daemon_and_baseline(tmp_path: Path) -> None:
    """A 3 s bench: both phases see (nearly) every pose, report the split and the ratios."""
    res = run_bench(3.0)
    for side in ("daemon", "baseline"):
        r = res[side]
        assert r["poses_published"] >= 250
        assert r["setpoints_matched"] >= 0.9 * r["poses_published"]
        assert r["own_matched"] >= 0.9 * r["poses_published"]
        # Every matched end-to-end delay is in + own + out, all > 0: the median exceeds own's.
        assert 0.0 < r["own_ms"]["p50"] < r["latency_ms"]["p50"]
        assert 0.0 < r["in_ms"]["p50"] < r["latency_ms"]["p50"]
        assert r["cpu_percent"] > 0.0
        assert r["rss_mb"] > 20.0
    names = {t["name"] for t in res["daemon"]["threads"]}
    assert {"main", "flightlog"} <= names
    assert res["ratios"]["cpu"] == pytest.approx(
        res["daemon"]["cpu_percent"] / res["baseline"]["cpu_percent"]
    )
    table = format_table(res)
    assert "baseline" in table
    assert "own (rx → sent) p99, ms" in table
