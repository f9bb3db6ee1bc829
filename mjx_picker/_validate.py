"""Small helpers that make config errors name the field and the allowed range."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any


class ConfigError(ValueError):
    """A config field holds a value outside what is allowed."""


def check_range(
    field: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> None:
    """Raises ConfigError unless ``low <= value <= high`` (bounds optional)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{field} must be a number, got {value!r}") from None
    if math.isnan(v):
        raise ConfigError(f"{field} must not be NaN")
    ok = True
    if low is not None:
        ok &= v >= low if low_inclusive else v > low
    if high is not None:
        ok &= v <= high if high_inclusive else v < high
    if not ok:
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        lb = "[" if low_inclusive and low is not None else "("
        hb = "]" if high_inclusive and high is not None else ")"
        raise ConfigError(f"{field} must be in {lb}{lo}, {hi}{hb}, got {value!r}")


def check_int_range(field: str, value: Any, low: int | None = None, high: int | None = None) -> None:
    """Raises ConfigError unless value is an int within [low, high]."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{field} must be an integer, got {value!r}")
    check_range(field, value, low, high)


def check_interval(field: str, interval: Sequence[float], low: float | None = None,
                   high: float | None = None, *, integer: bool = False) -> None:
    """Checks a (min, max) pair: both within [low, high] (integers if asked) and min <= max."""
    if len(interval) != 2:
        raise ConfigError(f"{field} must be a (min, max) pair, got {interval!r}")
    check_one = check_int_range if integer else check_range
    check_one(f"{field}[0]", interval[0], low, high)
    check_one(f"{field}[1]", interval[1], low, high)
    if interval[0] > interval[1]:
        raise ConfigError(f"{field} must satisfy min <= max, got {tuple(interval)!r}")


def check_int_interval(field: str, interval: Sequence[int], low: int | None = None,
                       high: int | None = None) -> None:
    """Checks an integer (min, max) pair."""
    check_interval(field, interval, low, high, integer=True)


def check_choice(field: str, value: Any, choices: Iterable[Any]) -> None:
    """Raises ConfigError unless value is one of choices."""
    choices = tuple(choices)
    if value not in choices:
        raise ConfigError(f"{field} must be one of {choices}, got {value!r}")


def check_vector(field: str, value: Sequence[float], length: int) -> None:
    """Checks that value is a finite vector of the given length."""
    if len(value) != length:
        raise ConfigError(f"{field} must have {length} entries, got {len(value)}")
    for i, v in enumerate(value):
        check_range(f"{field}[{i}]", v)
