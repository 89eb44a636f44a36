"""Typed option schemas: one place that says what each option may hold, shared by every layer.

An option (an estimator setting, an env keyword, a sweep config value) is a :class:`Spec`: its type, its range
(with upper bounds where a value means work: passes, windows, durations) and whether ``None`` is allowed.
``check_option`` turns a value into that type or raises :class:`OptionError` naming the option, what it expects
and what came; ``check_options`` does a whole mapping and lists the valid names (with a "did you mean") for an
unknown one. Values from the command line arrive as text or as the numbers ``parse_options`` read: booleans take
only ``true/false/1/0/yes/no/on/off``, numbers must be finite, ints must be whole.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ._errors import unknown_name

BOOLEAN_WORDS = {"true": True, "yes": True, "on": True, "1": True,
                 "false": False, "no": False, "off": False, "0": False}


class OptionError(ValueError):
    """An option value of the wrong type, out of its range, or an unknown option name."""


@dataclass(frozen=True)
class Spec:
    """What one option holds.

    Args:
        kind: ``float``, ``int``, ``bool``, ``str``, or ``object`` (anything: the receiver checks it).
        low, high: inclusive bounds of a number (None: unbounded); ``low_open`` / ``high_open`` make them exclusive.
        choices: the allowed strings of a ``str`` option.
        optional: ``None`` is allowed (it means "off" or "the default", as the option's docs say).
        unit: shown in messages (``s``, ``m``, ``Hz``).
    """

    kind: type
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    optional: bool = False
    unit: str = ""

    def describe(self) -> str:
        """``a number > 0 and <= 60 s`` and the like: what the option expects."""
        if self.kind is bool:
            text = "true or false"
        elif self.kind is str:
            text = "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        else:
            text = "an integer" if self.kind is int else "a finite number"
            parts = ([f"{'>' if self.low_open else '>='} {self.low:g}"] if self.low is not None else []) + (
                [f"{'<' if self.high_open else '<='} {self.high:g}"] if self.high is not None else [])
            text += (" " + " and ".join(parts)) if parts else ""
            text += f" {self.unit}" if self.unit and parts else ""
        return text + (" (or none)" if self.optional else "")


def positive(unit: str = "", high: float | None = None, optional: bool = False) -> Spec:
    """A finite float > 0 (at most ``high``)."""
    return Spec(float, 0.0, high, low_open=True, optional=optional, unit=unit)


def nonnegative(unit: str = "", high: float | None = None, kind: type = float) -> Spec:
    """A finite number >= 0 (at most ``high``)."""
    return Spec(kind, 0.0, high, unit=unit)


def check_option(owner: str, name: str, value: Any, spec: Spec) -> Any:
    """``value`` as ``spec``'s type, or :class:`OptionError` ``owner.name: expected ..., got ...`` (``owner name``
    where ``owner`` ends in a colon, as a file's name does)."""
    def fail(why: str = "") -> OptionError:
        where = f"{owner} {name}" if owner.endswith(":") else f"{owner}.{name}"
        return OptionError(f"{where}: expected {spec.describe()}, got {value!r}{why}")

    if spec.kind is object:
        return value
    if value is None or (isinstance(value, str) and value.lower() == "none" and spec.kind is not str):
        if spec.optional:
            return None
        raise fail()
    if spec.kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, int | float) and value in (0, 1):
            return bool(value)
        if isinstance(value, str) and value.lower() in BOOLEAN_WORDS:
            return BOOLEAN_WORDS[value.lower()]
        raise fail()
    if spec.kind is str:
        if not isinstance(value, str):
            raise fail()
        if spec.choices is not None and value not in spec.choices:
            raise unknown_name(f"{owner}.{name}", value, spec.choices)
        return value
    if isinstance(value, bool):  # True is an int in Python, never a number here
        raise fail()
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise fail() from None
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise fail() from None
    if not math.isfinite(number):
        raise fail()
    if spec.kind is int:
        if number != int(number):
            raise fail(" (not a whole number)")
        number = int(number)
    if spec.low is not None and (number <= spec.low if spec.low_open else number < spec.low):
        raise fail()
    if spec.high is not None and (number >= spec.high if spec.high_open else number > spec.high):
        raise fail(" (the upper bound keeps a run's work finite)" if spec.kind is int else "")
    return number


def check_options(owner: str, values: Mapping[str, Any], specs: Mapping[str, Spec]) -> dict[str, Any]:
    """Every value of ``values`` checked by its spec; an unknown name lists the valid ones."""
    out = {}
    for name, value in values.items():
        if name not in specs:
            if not specs:
                raise OptionError(f"{owner} takes no options, got {name}={value!r}")
            raise unknown_name(f"{owner} option", name, specs)
        out[name] = check_option(owner, name, value, specs[name])
    return out


def check_fields(obj: Any, specs: Mapping[str, Spec]) -> None:
    """Check (and coerce in place) the fields of a frozen dataclass ``obj`` named in ``specs`` (its __post_init__)."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        if f.name in specs:
            object.__setattr__(obj, f.name, check_option(owner, f.name, getattr(obj, f.name), specs[f.name]))
