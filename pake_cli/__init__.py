"""The ``pake`` command line (typer)."""
