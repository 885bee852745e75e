"""Benchmarks (DESIGN.md §6): one measurement side by side with its baseline, in one run."""
