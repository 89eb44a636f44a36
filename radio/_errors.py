"""Error helpers shared by every toa5g package (radio is the lowest layer)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UnknownNameError(KeyError, ValueError):
    """A name (scenario, estimator, trajectory, ...) that is not registered.

    Subclasses both KeyError (a failed lookup) and ValueError (a bad argument) so callers can catch
    either.
    """

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return str(self.args[0])


def unknown_name(kind: str, name: str, valid: Iterable[str]) -> UnknownNameError:
    """Build an error for an unknown ``name`` of ``kind`` that lists the valid names."""
    valid = sorted(valid)
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.5)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    return UnknownNameError(f"unknown {kind} {name!r}; valid: {', '.join(valid)}.{hint}")
