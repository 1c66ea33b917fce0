"""Learning-signal cache: hit, miss, stale and corrupt entries; atomic writes; location."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from companion.predictor.cache import (
    CacheStatus,
    LearningSignal,
    SignalCache,
    default_cache_dir,
    design_hash,
)


def _signal(mass_kg: float, key: str) -> LearningSignal:
    rng = np.random.default_rng(round(mass_kg * 1e3))
    return LearningSignal(
        mass_kg=mass_kg,
        d_l=rng.normal(size=770),
        e_p=rng.normal(size=770),
        e_a_pred=rng.normal(size=770),
        d_p=rng.normal(size=770),
        key=key,
    )


def test_cache_hit_and_miss(tmp_path: Path) -> None:
    """A stored entry is returned bit-identically; another mass is a miss."""
    cache = SignalCache(tmp_path)
    key = design_hash({"a": 1.0})
    sig = _signal(0.095, key)
    cache.put(sig)
    status, got = cache.lookup(0.095, key)
    assert status is CacheStatus.HIT
    assert got is not None
    np.testing.assert_array_equal(got.d_l, sig.d_l)
    np.testing.assert_array_equal(got.e_a_pred, sig.e_a_pred)
    assert cache.lookup(0.145, key) == (CacheStatus.MISS, None)
    assert not list(tmp_path.glob(".tmp-*"))


def test_cache_mass_quantised_to_resolution(tmp_path: Path) -> None:
    """Masses within half a resolution step share an entry (default 1 g)."""
    cache = SignalCache(tmp_path)
    key = design_hash({"a": 1.0})
    cache.put(_signal(cache.quantise(0.0951), key))
    assert cache.lookup(0.0954, key)[0] is CacheStatus.HIT
    assert cache.lookup(0.0956, key)[0] is CacheStatus.MISS
    coarse = SignalCache(tmp_path, mass_resolution_kg=0.005)
    assert coarse.paths(0.095)[0] != cache.paths(0.095)[0]


def test_cache_stale_entry_detected_and_removed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """An entry made for another design hash is reported stale, logged and never used."""
    cache = SignalCache(tmp_path)
    cache.put(_signal(0.1, design_hash({"q": [0.4425]})))
    new_key = design_hash({"q": [0.4426]})
    with caplog.at_level(logging.WARNING):
        assert cache.lookup(0.1, new_key) == (CacheStatus.STALE, None)
    assert "stale" in caplog.text
    assert cache.lookup(0.1, new_key)[0] is CacheStatus.MISS


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage", "no_sidecar", "bad_sidecar"])
def test_cache_corrupt_entry_detected(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, damage: str
) -> None:
    """Bit flips, truncation, garbage and broken sidecars are corrupt, logged, removed."""
    cache = SignalCache(tmp_path)
    key = design_hash({"x": 2})
    cache.put(_signal(0.12, key))
    npz, side = cache.paths(0.12)
    blob = bytearray(npz.read_bytes())
    if damage == "flip":
        blob[len(blob) // 2] ^= 0x01
        npz.write_bytes(bytes(blob))
    elif damage == "truncate":
        npz.write_bytes(bytes(blob[: len(blob) // 3]))
    elif damage == "garbage":
        npz.write_bytes(b"not an npz")
    elif damage == "no_sidecar":
        side.unlink()
    else:
        side.write_text("{not json")
    with caplog.at_level(logging.WARNING):
        assert cache.lookup(0.12, key) == (CacheStatus.CORRUPT, None)
    assert "corrupt" in caplog.text
    assert not npz.exists()
    cache.put(_signal(0.12, key))
    assert cache.lookup(0.12, key)[0] is CacheStatus.HIT


def test_cache_checksum_covers_embedded_key(tmp_path: Path) -> None:
    """A sidecar re-pointed to another design (checksum recomputed) is still caught."""
    import hashlib
    import json

    cache = SignalCache(tmp_path)
    cache.put(_signal(0.05, "k1"))
    npz, side = cache.paths(0.05)
    meta = json.loads(side.read_text())
    meta["key"] = "k2"
    meta["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    side.write_text(json.dumps(meta))
    assert cache.lookup(0.05, "k2")[0] is CacheStatus.CORRUPT


def test_cache_default_location_follows_systemd_then_xdg() -> None:
    """$STATE_DIRECTORY wins, then $XDG_CACHE_HOME/companion, then ~/.cache/companion."""
    env = {"STATE_DIRECTORY": "/var/lib/companion:/other", "XDG_CACHE_HOME": "/x", "HOME": "/h"}
    assert default_cache_dir(env) == Path("/var/lib/companion/learning_signals")
    del env["STATE_DIRECTORY"]
    assert default_cache_dir(env) == Path("/x/companion/learning_signals")
    del env["XDG_CACHE_HOME"]
    assert default_cache_dir(env) == Path("/h/.cache/companion/learning_signals")


def test_cache_design_hash_sensitive_to_every_float() -> None:
    """The design hash changes with a last-digit change of any coefficient."""
    base = {"Q": {"num": [0.0, 0.4425], "den": [1.0, -0.3679]}, "dt_s": 0.01, "method": "paper"}
    h0 = design_hash(base)
    assert design_hash({**base, "dt_s": 0.010000000000000002}) != h0
    assert design_hash({**base, "method": "lifted"}) != h0
    assert design_hash({**base, "Q": {"num": [0.0, 0.4425], "den": [1.0, -0.36790001]}}) != h0
    assert design_hash(dict(reversed(list(base.items())))) == h0
