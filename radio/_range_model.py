"""Fast statistical range models (the signal-level simulator is separate).

``gaussian``: white error with the one-sample quantization std c/(fs·√12) of the scenario.
``quantized``: the paper's real error mechanism (see the radio reference, §1): the ToA is an integer
sample index, so the range is the true range rounded to the scenario's sample grid c/fs, plus a
small thermal term. The error is a deterministic sawtooth in range, strongly correlated in time.
The grid's phase relative to each BS is unknown in practice; it is drawn once per BS and run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._errors import unknown_name
from ._layout import BsLayout
from ._measurement import RangeMeasurement
from ._scenario import Scenario, get_scenario

RANGE_MODELS = ("gaussian", "quantized")


@dataclass(frozen=True, kw_only=True)
class RangeModel:
    """Configuration of a statistical range model.

    Args:
        kind: ``"gaussian"`` or ``"quantized"``.
        rate_hz: ToA epochs per second, all BS at each epoch [Hz].
        thermal_sigma_m: std of the white thermal term added by ``quantized`` [m] (the CRLB of one
            comb-6 occasion at 10 dB/RE is 2-7 mm).
        random_grid_phase: draw the sample grid's phase per BS (True) or put it at range 0.
    """

    kind: str = "quantized"
    rate_hz: float = 5.0
    thermal_sigma_m: float = 0.005
    random_grid_phase: bool = True

    def __post_init__(self) -> None:
        if self.kind not in RANGE_MODELS:
            raise unknown_name("range model", self.kind, RANGE_MODELS)
        if not 0 < self.rate_hz <= 1000:
            raise ValueError(f"rate_hz must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if not self.thermal_sigma_m >= 0:
            raise ValueError(f"thermal_sigma_m must be >= 0 m, got {self.thermal_sigma_m!r}")

    def sigma_m(self, scenario: Scenario) -> float:
        """The 1-sigma range error an estimator should assume for this model [m]."""
        q = scenario.quantization_sigma_m
        return q if self.kind == "gaussian" else float(np.hypot(q, self.thermal_sigma_m))


def epoch_times(t_start: float, t_end: float, rate_hz: float) -> np.ndarray:
    """ToA epochs t_start + k/rate_hz for k = 0, 1, ... while <= t_end [s]."""
    n = int(np.floor((t_end - t_start) * rate_hz + 1e-9)) + 1
    return t_start + np.arange(max(n, 0)) / rate_hz


def simulate_ranges(
    t: np.ndarray,
    p_WU: np.ndarray,
    layout: BsLayout,
    scenario: Scenario | str,
    model: RangeModel,
    rng: np.random.Generator,
) -> list[RangeMeasurement]:
    """Ranges from every BS at every epoch.

    Args:
        t: (N,) epoch times [s].
        p_WU: (N, 3) true UE antenna positions in W at those times [m].
        layout: base stations.
        scenario: scenario (or its name) that sets the sample grid and sigma.
        model: the range model.
        rng: the generator every random draw comes from.

    Returns:
        N·K measurements, ordered by time, then BS.
    """
    scenario = get_scenario(scenario)
    t = np.asarray(t, dtype=float)
    p_WU = np.asarray(p_WU, dtype=float)
    if p_WU.shape != (len(t), 3):
        raise ValueError(f"p_WU must have shape ({len(t)}, 3), got {p_WU.shape}")
    d = np.linalg.norm(p_WU[:, None, :] - layout.p_WA[None, :, :], axis=2)  # (N, K)
    if model.kind == "gaussian":
        z = d + rng.normal(0.0, scenario.quantization_sigma_m, d.shape)
    else:
        step = scenario.sample_spacing_m
        phase = rng.uniform(0.0, step, len(layout)) if model.random_grid_phase else np.zeros(len(layout))
        z = np.round((d + phase) / step) * step - phase
        z = z + rng.normal(0.0, model.thermal_sigma_m, d.shape)
    sigma = model.sigma_m(scenario)
    cell = scenario.sample_spacing_m if model.kind == "quantized" else 0.0
    return [
        RangeMeasurement(float(t[i]), k, layout.p_WA[k], float(z[i, k]), sigma, quantization_m=cell)
        for i in range(len(t))
        for k in range(len(layout))
    ]


class RangeSampler:
    """Ranges epoch by epoch for a closed loop: the grid phase of each BS is drawn once, at construction.

    ``measure(t, p_WU)`` returns one RangeMeasurement per BS for the true antenna position at ``t``.
    """

    def __init__(self, layout: BsLayout, scenario: Scenario | str, model: RangeModel,
                 rng: np.random.Generator) -> None:
        self.layout, self.scenario, self.model, self._rng = layout, get_scenario(scenario), model, rng
        step = self.scenario.sample_spacing_m
        self._phase = rng.uniform(0.0, step, len(layout)) if model.random_grid_phase else np.zeros(len(layout))
        self.sigma_m = model.sigma_m(self.scenario)

    def measure(self, t: float, p_WU: np.ndarray) -> list[RangeMeasurement]:
        d = np.linalg.norm(np.asarray(p_WU, float)[None, :] - self.layout.p_WA, axis=1)
        if self.model.kind == "gaussian":
            z = d + self._rng.normal(0.0, self.scenario.quantization_sigma_m, d.shape)
            cell = 0.0
        else:
            cell = self.scenario.sample_spacing_m
            z = np.round((d + self._phase) / cell) * cell - self._phase
            z = z + self._rng.normal(0.0, self.model.thermal_sigma_m, d.shape)
        return [RangeMeasurement(float(t), k, self.layout.p_WA[k], float(z[k]), self.sigma_m, quantization_m=cell)
                for k in range(len(d))]
