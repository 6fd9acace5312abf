"""Validation of configuration values: the suite's one error type and its checks.

A configuration dataclass declares a field's allowed values where the field is declared, e.g.
``kp: float = ranged(0.0183, 0.0, None)`` or ``method: str = one_of("sugeno", ("sugeno", "mamdani"))``, and calls
:func:`check_fields` in ``__post_init__`` (followed by any check that relates several fields). Every failed check
raises :class:`ConfigError` naming the class, the field, the value and the allowed range.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["ConfigError", "check_name", "check_range", "check_positive", "check_choice", "check_interval",
           "check_fields", "ranged", "positive", "one_of", "interval"]

_CHECK = "sharedenv.check"
"""Field-metadata key of a field's check: a callable (obj, field name) -> None."""


class ConfigError(ValueError):
    """A configuration value or key is invalid. The message names the field, the value and the allowed range."""


def check_range(obj: object, name: str, low: float | None = None, high: float | None = None,
                low_open: bool = False, high_open: bool = False) -> None:
    """Raise :class:`ConfigError` unless ``low <(=) getattr(obj, name) <(=) high`` and it is finite."""
    value = getattr(obj, name)
    cls = type(obj).__name__
    lo_b = "(" if low_open else "["
    hi_b = ")" if high_open else "]"
    allowed = f"{lo_b}{'-inf' if low is None else low}, {'inf' if high is None else high}{hi_b}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{cls}.{name} = {value!r}: expected a number in {allowed}")
    ok = math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise ConfigError(f"{cls}.{name} = {value!r} is out of range; allowed {allowed}")


def check_positive(obj: object, *names: str) -> None:
    """Raise :class:`ConfigError` unless each named field is a finite number > 0."""
    for name in names:
        check_range(obj, name, 0.0, None, low_open=True)


def check_choice(obj: object, name: str, allowed: Sequence[Any]) -> None:
    """Raise :class:`ConfigError` unless ``getattr(obj, name)`` is one of ``allowed``."""
    value = getattr(obj, name)
    if value not in allowed:
        raise ConfigError(f"{type(obj).__name__}.{name} = {value!r}; allowed one of {tuple(allowed)}")


def check_interval(obj: object, name: str, low: float, high: float) -> None:
    """Raise :class:`ConfigError` unless ``getattr(obj, name)`` is (a, b) with low ≤ a ≤ b ≤ high (a range to
    draw from; ``[x, x]`` fixes a value)."""
    value = getattr(obj, name)
    cls = type(obj).__name__
    allowed = f"[a, b] with {low} ≤ a ≤ b ≤ {high}"
    ok = (isinstance(value, tuple) and len(value) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))
    if not ok or not (low <= value[0] <= value[1] <= high):
        raise ConfigError(f"{cls}.{name} = {value!r} is out of range; allowed {allowed}")


MAX_NAME_LENGTH = 200
"""Longest name (driver, condition, scenario) accepted [characters]."""


def check_name(obj: object, name: str) -> None:
    """Raise :class:`ConfigError` unless ``getattr(obj, name)`` is a usable name: a non-empty string of at most
    :data:`MAX_NAME_LENGTH` printable characters (no NUL, no control characters such as newlines, not only
    spaces). Names appear in file names, logs and report tables."""
    value = getattr(obj, name)
    cls = type(obj).__name__
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{cls}.{name} = {value!r}: expected a non-empty name")
    if len(value) > MAX_NAME_LENGTH or not value.isprintable():
        raise ConfigError(f"{cls}.{name} = {value[:60]!r}: expected at most {MAX_NAME_LENGTH} printable "
                          "characters (no NUL, tab, newline or other control character)")


def check_fields(obj: object) -> None:
    """Run the check declared on every field of the dataclass ``obj`` (in declaration order)."""
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        check = f.metadata.get(_CHECK)
        if check is not None:
            check(obj, f.name)


def _checked(default: Any, check: Callable[..., None]) -> Any:
    return dataclasses.field(default=default, metadata={_CHECK: check})


def ranged(default: float, low: float | None = None, high: float | None = None, *, low_open: bool = False,
           high_open: bool = False) -> Any:
    """A dataclass field with a default, checked by :func:`check_range` (None: unbounded on that side)."""
    return _checked(default, functools.partial(check_range, low=low, high=high, low_open=low_open,
                                               high_open=high_open))


def positive(default: float) -> Any:
    """A dataclass field with a default, checked to be a finite number > 0."""
    return _checked(default, check_positive)


def one_of(default: Any, allowed: Sequence[Any]) -> Any:
    """A dataclass field with a default, checked to be one of ``allowed``."""
    return _checked(default, functools.partial(check_choice, allowed=allowed))


def interval(default: tuple[float, float], low: float, high: float) -> Any:
    """A dataclass field holding a range [a, b] to draw from, checked by :func:`check_interval`."""
    return _checked(default, functools.partial(check_interval, low=low, high=high))
