"""Benchmarks of peglab (`make bench`): scripts, not part of the product; see benchmarks/bench.py."""
