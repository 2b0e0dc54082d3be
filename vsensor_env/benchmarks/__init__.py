"""Benchmarks run by ``vsensor bench TARGET``; each prints its figures (medians)."""
