"""The range message every radio model emits and every estimator consumes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class RangeMeasurement:
    """One ToA range from the UE antenna to a base station.

    Args:
        t: time of the ToA epoch [s].
        bs_id: row of the base station in its layout.
        p_WA: (3,) BS antenna position in W [m].
        range: measured range c·ToA [m].
        sigma: 1-sigma of the range error the model assumes [m].
    """

    t: float
    bs_id: int
    p_WA: np.ndarray
    range: float
    sigma: float
