"""Evaluation: the paper's metrics (DESIGN.md §5) shared by every method and stage."""
