"""Simulation building blocks (PyBullet)."""
