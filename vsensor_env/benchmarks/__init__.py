"""Benchmarks run by ``vsensor perf TARGET``; each prints its figures (medians)."""
