"""Evaluation: the paper's metrics (docs/design.md) shared by every method and stage."""
