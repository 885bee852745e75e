"""Range checks of config values, each a one-line PakeError naming the key, its value and the
range expected: what a config class's ``validate`` is made of (pake/config.py). A NaN or an
infinity is out of every range."""

from __future__ import annotations

import math
from collections.abc import Iterable

from pake.errors import PakeError


def _fail(key: str, value: object, expected: str) -> None:
    raise PakeError(f"{key}={value!r}: expected {expected}")


def at_least(key: str, value: int, low: int) -> None:
    """An integer count of at least ``low``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        _fail(key, value, f"an integer >= {low}")


def between(
    key: str, value: float, low: float, high: float = math.inf, low_open: bool = False, high_open: bool = False
) -> None:
    """A finite number in the interval from ``low`` to ``high`` (each end open or closed)."""
    finite = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    above = finite and (value > low if low_open else value >= low)
    below = finite and (value < high if high_open else value <= high)
    if not (above and below):
        left, right = ("(" if low_open else "["), (")" if high_open or high == math.inf else "]")
        _fail(key, value, f"a finite number in {left}{low:g}, {high:g}{right}")


def finite(key: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(key, value, "a finite number")


def positive(key: str, value: float) -> None:
    between(key, value, 0.0, low_open=True)


def non_negative(key: str, value: float) -> None:
    between(key, value, 0.0)


def share(key: str, value: float) -> None:
    """A probability or fraction, in [0, 1]."""
    between(key, value, 0.0, 1.0)


def layer_sizes(key: str, value: Iterable[int]) -> None:
    """A non-empty list of positive layer widths."""
    sizes = list(value)
    if not sizes or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in sizes):
        _fail(key, sizes, "a non-empty list of positive layer widths")
