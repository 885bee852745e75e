"""Kinematics: batched FK of the partial reference chain, rotation helpers."""

from pake.kinematics.fk import PartialChain

__all__ = ["PartialChain"]
