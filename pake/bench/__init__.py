"""Benchmarks (docs/design.md): one measurement side by side with its baseline, in one run."""
