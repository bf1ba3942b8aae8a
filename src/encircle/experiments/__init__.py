"""Metrics, comparisons, sweeps and benchmarks."""
