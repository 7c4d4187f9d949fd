"""The kinds a config field may hold, and one wording for a value of the wrong kind.

`TaskConfig`, `PPOConfig` and `SweepConfig` check each field against its kind when built, so a
wrong type is refused by name before any compile, in the same words everywhere:

    >>> mismatch("a whole number", "four")
    "expected a whole number, got str 'four'"

A NumPy scalar counts as its Python kind; a bool is never a number. This module imports nothing
beyond the standard library.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any


def is_number(value: Any) -> bool:
    """A real number (int, float or a NumPy scalar of either), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def is_whole(value: Any) -> bool:
    """An integer (int or a NumPy integer), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_pair(value: Any, item: Callable[[Any], bool] = is_number) -> bool:
    """A tuple or list of two values of kind `item` (a [low, high] range)."""
    return isinstance(value, (tuple, list)) and len(value) == 2 and all(map(item, value))


def mismatch(want: str, value: Any) -> str:
    """'expected <want>, got <type> <value>', with a hint where YAML read a number as text."""
    hint = ""
    if isinstance(value, str):
        try:
            float(value)
            hint = f" (YAML read {value!r} as text: NaN and infinity are spelled .nan and .inf)"
        except ValueError:
            pass
    elif "whole" in want and isinstance(value, float) and value.is_integer():
        hint = f" (write {int(value)})"
    return f"expected {want}, got {type(value).__name__} {value!r}{hint}"
