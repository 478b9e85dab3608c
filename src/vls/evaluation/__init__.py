"""Benchmarks and, later, the evaluation harness (methods, baselines, ablations, reports)."""
