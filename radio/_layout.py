"""Base-station layouts: the paper's five BS and user-supplied ones."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PAPER_BS_POSITIONS = np.array(
    [[-10.0, -7.0, 2.0], [7.0, 13.0, 3.0], [25.0, -35.0, 4.0], [-6.0, 9.0, 5.0], [-4.0, -14.0, 6.0]]
)
"""p_WA of the paper's BS1..BS5 in the EuRoC Vicon frame W [m]; "k BS" means the first k rows."""


@dataclass(frozen=True, kw_only=True)
class BsLayout:
    """Positions of the base-station antennas.

    Args:
        p_WA: (K, 3) antenna positions in W [m].
        names: K names (default ``BS1..BSK``); ``bs_id`` in a RangeMeasurement is the row index.
    """

    p_WA: np.ndarray
    names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        p = np.array(self.p_WA, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
            raise ValueError(f"p_WA must have shape (K, 3) with K >= 1, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("p_WA must be finite (no NaN/inf) [m]")
        p.setflags(write=False)
        object.__setattr__(self, "p_WA", p)
        names = self.names or tuple(f"BS{k + 1}" for k in range(len(p)))
        if len(names) != len(p):
            raise ValueError(f"got {len(names)} names for {len(p)} base stations")
        object.__setattr__(self, "names", tuple(names))

    def __len__(self) -> int:
        return len(self.p_WA)

    @classmethod
    def paper(cls, n_bs: int = 5) -> BsLayout:
        """The first ``n_bs`` (2..5) of the paper's base stations."""
        if not 2 <= n_bs <= len(PAPER_BS_POSITIONS):
            raise ValueError(f"the paper's layout has 2..5 BS, got n_bs={n_bs!r}")
        return cls(p_WA=PAPER_BS_POSITIONS[:n_bs])
