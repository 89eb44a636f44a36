"""Fast statistical range models (the signal-level simulator is separate).

``gaussian``: white error with the one-sample quantization std c/(fs·√12) of the scenario.
``quantized``: the paper's real error mechanism (see the radio reference, §1): the ToA is an integer
sample index, so the range is the true range rounded to the scenario's sample grid c/fs, plus a
small thermal term. The error is a deterministic sawtooth in range, strongly correlated in time.
The grid's phase relative to each BS is unknown in practice; it is drawn once per BS and run.

An unsynchronized UE samples on its own clock, so its grid sits at the clock's offset: the clock term of a
pseudorange (``offset_m``, c·(b_u − δ_i)) goes into the range before the rounding, and a drifting clock moves the grid
under a vehicle at rest (with a known clock, as in the paper, the grid stands still and so does the error).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._deployment import NlosModel
from ._errors import unknown_name
from ._layout import BsLayout
from ._measurement import RangeMeasurement
from ._scenario import SPEED_OF_LIGHT, Scenario, get_scenario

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


ScenarioSpec = Scenario | str | Sequence[Scenario | str]
"""One scenario for every BS, or one per BS."""


def _per_bs(scenario: ScenarioSpec, n_bs: int) -> list[Scenario]:
    if isinstance(scenario, Scenario | str):
        return [get_scenario(scenario)] * n_bs
    scenarios = [get_scenario(s) for s in scenario]
    if len(scenarios) != n_bs:
        raise ValueError(f"got {len(scenarios)} scenarios for {n_bs} base stations")
    return scenarios


class NlosExcess:
    """The excess range of obstructed links (``NlosModel``), one spatially correlated deviate per link.

    Each link's normal deviate x follows the UE: x ← ρ·x + √(1 − ρ²)·e with ρ = exp(−Δs / decorrelation_m) over
    the distance Δs the UE moved since the last epoch; an obstructed link's excess range is c·10^(μ + σ·x).
    Its white spread is the thermal term scaled by the loss (CRLB ∝ 1/√SNR: ×10^(L/20), L capped at 40 dB).
    """

    def __init__(self, nlos: NlosModel, n_links: int, thermal_sigma_m: float, rng: np.random.Generator) -> None:
        self.nlos, self.thermal_sigma_m, self._rng = nlos, thermal_sigma_m, rng
        self._x = rng.standard_normal(n_links)
        self._p: np.ndarray | None = None

    def step(self, p_WU: np.ndarray, loss_db: np.ndarray) -> np.ndarray:
        """(K,) the range error of each link at this epoch [m] (0 where ``loss_db`` is 0)."""
        e = self._rng.standard_normal((2, len(self._x)))
        if self._p is not None:
            rho = math.exp(-float(np.linalg.norm(p_WU - self._p)) / self.nlos.decorrelation_m)
            self._x = rho * self._x + math.sqrt(1.0 - rho * rho) * e[0]
        self._p = np.array(p_WU, float)
        blocked = loss_db > 0
        excess = SPEED_OF_LIGHT * 10.0 ** (self.nlos.lg_delay_mu + self.nlos.lg_delay_sigma * self._x)
        spread = self.thermal_sigma_m * 10.0 ** (np.minimum(loss_db, 40.0) / 20.0)
        return np.where(blocked, excess + spread * e[1], 0.0)


def _ranges(d: np.ndarray, model: RangeModel, steps: np.ndarray, phase: np.ndarray, q_sigma: np.ndarray,
            rng: np.random.Generator) -> np.ndarray:
    """Measured ranges for true (or NLOS-lengthened) distances d (..., K)."""
    if model.kind == "gaussian":
        return d + rng.normal(0.0, q_sigma, d.shape)
    z = np.round((d + phase) / steps) * steps - phase
    return z + rng.normal(0.0, model.thermal_sigma_m, d.shape)


def simulate_ranges(
    t: np.ndarray,
    p_WU: np.ndarray,
    layout: BsLayout,
    scenario: ScenarioSpec,
    model: RangeModel,
    rng: np.random.Generator,
    loss_db: np.ndarray | None = None,
    nlos: NlosModel | None = None,
    offset_m: np.ndarray | None = None,
) -> list[RangeMeasurement]:
    """Ranges from every BS at every epoch.

    Args:
        t: (N,) epoch times [s].
        p_WU: (N, 3) true UE antenna positions in W at those times [m].
        layout: base stations.
        scenario: scenario (or its name) that sets the sample grid and sigma; or one per BS.
        model: the range model.
        rng: the generator every random draw comes from.
        loss_db: (N, K) penetration loss of each link [dB] (0: line of sight), e.g. ``Deployment.loss_db``;
            None: every link in line of sight (and no NLOS draws, so the ranges are those of a clear site).
        nlos: the ``NlosModel`` of obstructed links (default: the TR 38.901 §7.6.9 one).
        offset_m: (N, K) what the clocks add to each link before the receiver's sample grid [m] (a pseudorange's
            c·(b_u − δ_i), ``MeasurementMaker.offsets_m``); None: nothing (the UE clock known).

    Returns:
        N·K measurements, ordered by time, then BS; with ``loss_db`` each says whether it was in line of sight.
    """
    scenarios = _per_bs(scenario, len(layout))
    t = np.asarray(t, dtype=float)
    p_WU = np.asarray(p_WU, dtype=float)
    if p_WU.shape != (len(t), 3):
        raise ValueError(f"p_WU must have shape ({len(t)}, 3), got {p_WU.shape}")
    d = np.linalg.norm(p_WU[:, None, :] - layout.p_WA[None, :, :], axis=2)  # (N, K)
    if offset_m is not None:
        offset_m = np.asarray(offset_m, float)
        if offset_m.shape != d.shape:
            raise ValueError(f"offset_m must have shape {d.shape} (epochs, BS), got {offset_m.shape}")
        d = d + offset_m
    steps = np.array([s.sample_spacing_m for s in scenarios])
    q_sigma = np.array([s.quantization_sigma_m for s in scenarios])
    phase = np.zeros(len(layout))
    if model.kind == "quantized" and model.random_grid_phase:
        phase = rng.uniform(0.0, steps, len(layout))
    z = _ranges(d, model, steps, phase, q_sigma, rng)
    los = None
    if loss_db is not None:
        loss_db = np.asarray(loss_db, float)
        if loss_db.shape != d.shape:
            raise ValueError(f"loss_db must have shape {d.shape} (epochs, BS), got {loss_db.shape}")
        excess = NlosExcess(nlos or NlosModel(), len(layout), model.thermal_sigma_m, rng)
        extra = np.array([excess.step(p, loss) for p, loss in zip(p_WU, loss_db, strict=True)])
        blocked = loss_db > 0
        z = np.where(blocked, _ranges(d + extra, model, steps, phase, q_sigma, rng), z)
        los = ~blocked
    sigma = [model.sigma_m(s) for s in scenarios]
    cell = steps if model.kind == "quantized" else np.zeros(len(layout))
    return [
        RangeMeasurement(float(t[i]), k, layout.p_WA[k], float(z[i, k]), sigma[k], quantization_m=float(cell[k]),
                         los=None if los is None else bool(los[i, k]))
        for i in range(len(t))
        for k in range(len(layout))
    ]


class RangeSampler:
    """Ranges epoch by epoch for a closed loop: the grid phase of each BS is drawn once, at construction.

    ``measure(t, p_WU, loss_db, offset_m)`` returns one RangeMeasurement per BS for the true antenna position at
    ``t``; with ``nlos`` (a deployment with obstacles), ``loss_db`` (K,) says which links are obstructed at this
    epoch; ``offset_m`` (K,) is what the clocks add before the sample grid (as in ``simulate_ranges``).
    """

    def __init__(self, layout: BsLayout, scenario: ScenarioSpec, model: RangeModel,
                 rng: np.random.Generator, nlos: NlosModel | None = None) -> None:
        scenarios = _per_bs(scenario, len(layout))
        self.layout, self.model, self._rng = layout, model, rng
        self._steps = np.array([s.sample_spacing_m for s in scenarios])
        self._q_sigma = np.array([s.quantization_sigma_m for s in scenarios])
        # drawn for both kinds (the gaussian model ignores it), so that a seed gives the same ranges as it always did
        self._phase = rng.uniform(0.0, self._steps, len(layout)) if model.random_grid_phase else np.zeros(len(layout))
        self._sigma = [model.sigma_m(s) for s in scenarios]
        self._cell = [float(c) for c in (self._steps if model.kind == "quantized" else np.zeros(len(layout)))]
        self._excess = None if nlos is None else NlosExcess(nlos, len(layout), model.thermal_sigma_m, rng)

    def measure(self, t: float, p_WU: np.ndarray, loss_db: np.ndarray | None = None,
                offset_m: np.ndarray | None = None) -> list[RangeMeasurement]:
        p_WU = np.asarray(p_WU, float)
        d = np.linalg.norm(p_WU[None, :] - self.layout.p_WA, axis=1)
        if offset_m is not None:
            d = d + offset_m
        z = _ranges(d, self.model, self._steps, self._phase, self._q_sigma, self._rng)
        los = [None] * len(d)
        if self._excess is not None:
            loss_db = np.zeros(len(d)) if loss_db is None else np.asarray(loss_db, float)
            extra = self._excess.step(p_WU, loss_db)
            blocked = loss_db > 0
            if blocked.any():
                z = np.where(blocked, _ranges(d + extra, self.model, self._steps, self._phase, self._q_sigma,
                                              self._rng), z)
            los = (~blocked).tolist()
        return [RangeMeasurement(float(t), k, self.layout.p_WA[k], float(z[k]), self._sigma[k],
                                 quantization_m=self._cell[k], los=los[k]) for k in range(len(d))]
