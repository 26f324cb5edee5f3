"""The configuration error of the whole package and the kit that every config section validates
with (environment, algorithms, scheduler, safety layer, run). The rod model's own parameters
(``physics.RodParams``) check their ranges themselves; the environment config reports their
errors as this ``ConfigError``.

A bad value raises ``ConfigError`` with one line naming the field (``section.field``), the
allowed range and the value given; an unknown field names its section and the nearest valid
names ("did you mean").
"""

from __future__ import annotations

import difflib
import math
from typing import Any, Iterable


class ConfigError(ValueError):
    """A configuration field is missing, unknown or out of range; the message names it."""


def is_int(v: Any) -> bool:
    """An integer (not a bool)."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_num(v: Any) -> bool:
    """A finite real number (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def is_widths(v: Any) -> bool:
    """A non-empty tuple of positive integers (MLP widths)."""
    return isinstance(v, tuple) and len(v) >= 1 and all(is_int(h) and h >= 1 for h in v)


class Checker:
    """``need(ok, field, allowed)`` raises ``ConfigError("<section>.<field> must be <allowed>,
    got <value>")`` unless ``ok``; the value is read from ``obj``."""

    def __init__(self, section: str, obj: Any):
        self.section, self.obj = section, obj

    def need(self, ok: bool, field: str, allowed: str) -> None:
        if not ok:
            raise ConfigError(f"{self.section}.{field} must be {allowed}, got {getattr(self.obj, field)!r}")

    def flags(self, *fields: str) -> None:
        """Each of ``fields`` is a bool."""
        for f in fields:
            self.need(isinstance(getattr(self.obj, f), bool), f, "true or false")


def fail_at(path: str, allowed: str, value: Any) -> None:
    """Raise the error of a nested field ``path`` (the environment config's dotted paths)."""
    raise ConfigError(f"config field '{path}' must be {allowed}, got {value!r}")


def number_at(path: str, v: Any, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
              integer: bool = False):
    """``v`` as a float (an int with ``integer``) after checking it lies in [lo, hi] ((lo, hi]
    with ``lo_open``) and is finite; ``fail_at`` otherwise."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and int(v) != v):
        fail_at(path, "an integer" if integer else "a number", v)
    ok = (v > lo if lo_open else v >= lo) and v <= hi and math.isfinite(v)
    if not ok:
        fail_at(path, f"in {'(' if lo_open else '['}{lo}, {hi}]", v)
    return int(v) if integer else float(v)


def suggest(name: str, allowed: Iterable[str]) -> str:
    """' (did you mean 'x'?)' for the nearest of ``allowed`` to ``name``, or ''."""
    close = difflib.get_close_matches(str(name), sorted(allowed), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def unknown_field(section: str, name: str, allowed: Iterable[str]) -> ConfigError:
    """The error for an unknown field ``name`` of ``section`` ('' for the top level)."""
    allowed = sorted(allowed)
    where = f"{section}.{name}" if section else repr(name)
    kind = "field" if section else "top-level field"
    return ConfigError(f"unknown {kind} {where}{suggest(name, allowed)}; allowed: {allowed}")
