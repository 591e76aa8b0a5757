"""Benchmarks: ``python -m bench.catalog``, ``python -m bench.sim`` (``make bench`` runs them all)."""
