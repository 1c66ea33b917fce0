"""Benchmarks that need the installed package: ``companion bench`` (the daemon's hot path,
:mod:`companion.bench.hot_path`, against the minimal loop of
:mod:`companion.bench.minimal_loop` in the same run). The scripts in ``benchmarks/`` use
them."""
