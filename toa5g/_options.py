"""``KEY=VALUE`` option strings (``--option``) to keyword options: shared by the CLI and the sweep."""

from __future__ import annotations

from collections.abc import Sequence

_BOOLEANS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}
"""The words read as booleans (``quantization_aware=no`` is False: before, any non-empty string was truthy)."""


def estimator_options_from(items: Sequence[str], estimator: str) -> dict[str, object]:
    """``--option KEY=VALUE`` strings checked against the options ``estimator`` declares (types, ranges, names),
    before any work is done; errors start with ``--option``."""
    from toa5g.estimators import estimator_options
    from toa5g.radio import check_options

    options = parse_options(items)
    specs = estimator_options(estimator)
    if specs is None:
        return options
    try:
        return {**options, **check_options(estimator, options, specs)}
    except ValueError as exc:
        raise type(exc)(f"--option: {exc}") from None


def gains_from(items: Sequence[str]):
    """``--gain KEY=VALUE`` strings as a ``GeometricGains`` (None when there are none); errors start with ``--gain``."""
    from toa5g.env import GeometricGains
    from toa5g.env._control import GAIN_OPTIONS
    from toa5g.radio import check_options

    if not items:
        return None
    values = parse_options(items, "--gain")
    try:
        return GeometricGains(**check_options("GeometricGains", values, GAIN_OPTIONS))
    except ValueError as exc:
        raise type(exc)(f"--gain: {exc}") from None


def parse_options(items: Sequence[str], flag: str = "--option") -> dict[str, object]:
    """``KEY=VALUE`` strings to keyword options: numbers, true/false (also yes/no, on/off), none, else the string."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"{flag} expects KEY=VALUE with a Python name as KEY, got {item!r}")
        low = raw.lower()
        if low in _BOOLEANS:
            out[key] = _BOOLEANS[low]
        elif low == "none":
            out[key] = None
        else:
            try:
                out[key] = int(raw)
            except ValueError:
                try:
                    out[key] = float(raw)
                except ValueError:
                    out[key] = raw
    return out
