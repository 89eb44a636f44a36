"""``KEY=VALUE`` option strings (``--option``) to keyword options: shared by the CLI and the sweep."""

from __future__ import annotations

from collections.abc import Sequence


def parse_options(items: Sequence[str]) -> dict[str, object]:
    """``KEY=VALUE`` strings to keyword options: numbers, true/false/none, else the string."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--option expects KEY=VALUE with a Python name as KEY, got {item!r}")
        low = raw.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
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
