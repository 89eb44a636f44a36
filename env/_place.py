"""Base-station placement: choose mounting points that minimize the posterior position bound along a flight.

``place_base_stations(deployment, candidates, n_bs, sequence)`` picks ``n_bs`` of the candidate mounting points
for the site ``deployment`` so that the filtering bound of IMU + range fusion (``position_bound``, the posterior
Cramér–Rao bound along the known reference flight, its ``filter_rms_m``) is as small as it gets, and reports the
chosen set and its bound for every N from ``n_min`` to ``n_bs``. ``deployment_bound`` gives the same number for a
deployment's own first N base stations (the comparison).

The flight: the reference motion of ``sequence`` (``builtin:NAME``, a EuRoC folder or a trajectory file, as for
``toa5g replay``) evaluated on a 200 Hz IMU grid (ideal gyro and specific force from the motion, as ``run_replay``
builds the bound), ToA epochs at the deployment's ``radio.rate_hz`` (all chosen BS at every epoch).

Range sigma of a line-of-sight link: the one the deployment's radio hands its estimators (``RangeModel.sigma_m`` of
the scenario for ``gaussian``/``quantized``, ``SignalRadio.range_sigma_m`` for ``signal``). A link the obstacles
block at an epoch (``Deployment.loss_db`` > 0 there) gets ``nlos_sigma_m``; by default (``nlos_range_sigma_m``) the
LOS sigma combined with the root-mean-square of the deployment's NLOS excess delay: the excess range is
c·10^(μ + σ·x), x ~ N(0, 1), whose second moment is (c·10^μ)²·exp(2(σ·ln 10)²), so its RMS is
c·10^μ·exp((σ·ln 10)²) (22 m for TR 38.901's μ = −7.5, σ = 0.4). The mean square, not the spread about the mean:
an estimator that takes the link for LOS does not know the bias, so all of it is error to it. This is a Gaussian,
white stand-in for a biased error that stays correlated over metres, so it still credits an obstructed link with
some information; pass ``nlos_sigma_m=math.inf`` to drop obstructed links altogether.

Search, for each N from 1 to ``n_bs``: where the candidates have at most ``exhaustive_sets`` N-subsets, all of them
are scored (the best among the candidates, e.g. N = 3 of 41 points); otherwise greedy forward selection over a beam:
every set of the ``beam_width`` best of N − 1 grows by every unchosen candidate and the best ``beam_width`` of those
are kept (``beam_width=1``: plain greedy, add the candidate that lowers the bound most), and then (``swap``) the
best ``refine`` of them are refined by swap passes (replace one chosen point by an unchosen one while that lowers
the bound, the best swap first). The best set of N − 1 is always grown, so the bound never grows with N.

Scoring a set does not rerun ``position_bound`` (about a second on a 2-minute flight): between two ToA epochs the
covariance recursion is affine in the covariance after the last update and does not depend on the base stations, so
one pass over the 200 Hz flight reduces it to a per-epoch transition (Φ, Q) and a per-epoch linear functional (W, c)
with Σ_ticks trace P_pos(tick) = Σ_epochs ⟨P⁺, W⟩ + c. A set then costs one 15 × 15 update per epoch, batched over
all sets scored together, with the ranges of an epoch folded into their 3 × 3 position information M = Σ u·uᵀ/σ² (P⁺
= P⁻ − A·M(I + B·M)⁻¹·Aᵀ, A = P⁻[:, pos], B = P⁻[pos, pos], the batch form of the sequential scalar updates). This
is the full flight, not a decimated one, and it equals ``position_bound`` up to rounding; the bound reported for
each chosen set (``PlacementStep.bound_m``) is ``position_bound`` itself.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from toa5g.estimators import EskfConfig
from toa5g.radio import (
    MAX_BS,
    BaseStation,
    Deployment,
    get_deployment,
    write_text_atomic,
)

from ._candidates import candidate_positions
from ._placement_bound import (
    PlacementFlight,
    ReducedBound,
    flight_bound,
    link_information,
    link_sigmas,
    los_range_sigma_m,
    nlos_range_sigma_m,
    placement_flight,
)

MIN_DISTANCE_M = 0.01  # a candidate this close to the flight at an epoch has no direction: dropped
SCORE_BATCH = 64  # candidate sets scored together (larger batches gain little, and their products go multithreaded)


# -- results -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PlacementStep:
    """The chosen set for one N.

    Args:
        n: the number of base stations. indices: their rows in ``PlacementResult.candidates``, in greedy order
            within the set (each prefix adds the member that lowers its bound most); positions: (n, 3) [m].
        bound_m: ``position_bound(...).filter_rms_m()`` of the set on the full flight [m].
        search_bound_m: the same bound as the search computed it (the reduced recursion) [m].
        baseline_m: the bound of the deployment's own first n BS on the same flight (None: it has fewer) [m].
        nlos_fraction: the share of the set's links the obstacles block.
        exhaustive: every n-subset of the candidates was scored (the set is the best among them); else the
            greedy beam search with swaps chose it.
    """

    n: int
    indices: tuple[int, ...]
    positions: np.ndarray
    bound_m: float
    search_bound_m: float
    baseline_m: float | None
    nlos_fraction: float
    exhaustive: bool = False

    @property
    def gain(self) -> float | None:
        """1 − bound / baseline (0.4: the chosen set's bound is 40 % below the deployment's), None without one."""
        return None if self.baseline_m is None else 1.0 - self.bound_m / self.baseline_m


@dataclass(frozen=True, eq=False)
class PlacementResult:
    """What ``place_base_stations`` chose, with the flight, the candidates and the range model it used."""

    deployment: Deployment
    flight: PlacementFlight = field(repr=False)
    candidates: np.ndarray = field(repr=False)
    candidate_source: str
    dropped: dict[str, int]
    sigma_m: float
    nlos_sigma_m: float
    swap: bool
    beam_width: int
    refine: int
    steps: tuple[PlacementStep, ...]
    timing_s: dict[str, float]

    @property
    def n_bs(self) -> int:
        return self.steps[-1].n

    def step(self, n: int | None = None) -> PlacementStep:
        """The chosen set of ``n`` BS (default: the largest)."""
        n = self.n_bs if n is None else n
        for s in self.steps:
            if s.n == n:
                return s
        raise ValueError(f"placement: no result for {n} BS (have {self.steps[0].n}..{self.n_bs})")

    def placed(self, n: int | None = None) -> Deployment:
        """The deployment with its base stations replaced by the chosen ``n`` (ids P1..Pn, in greedy order within
        the set: its first K are a good K-set, though not the one placed for K, ``placed(K)``) at the ToA rate the
        placement assumed."""
        s = self.step(n)
        base = self.deployment.name.split(":")[0]
        bs = tuple(BaseStation(id=f"P{k + 1}", position=tuple(float(v) for v in p)) for k, p in enumerate(s.positions))
        radio = replace(self.deployment.radio, rate_hz=self.flight.rate_hz)
        return replace(self.deployment, name=f"placed-{base}", bs=bs, radio=radio, source="")

    def save(self, path: str | os.PathLike, n: int | None = None) -> Path:
        """Write ``placed(n)`` as a deployment file (TOML/YAML/JSON by suffix); ``Deployment.load`` reads it."""
        return self.placed(n).save(path)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {
            "sequence": self.flight.name, "duration_s": self.flight.duration_s, "imu_ticks": len(self.flight.t),
            "toa_epochs": len(self.flight.t_epoch), "rate_hz": self.flight.rate_hz,
            "deployment": self.deployment.name, "candidates": self.candidate_source,
            "n_candidates": len(self.candidates), "dropped": dict(self.dropped), "sigma_m": self.sigma_m,
            "nlos_sigma_m": None if math.isinf(self.nlos_sigma_m) else self.nlos_sigma_m, "swap": self.swap,
            "beam_width": self.beam_width, "refine": self.refine,
            "steps": [{"n": s.n, "bound_m": s.bound_m, "search_bound_m": s.search_bound_m,
                       "baseline_m": s.baseline_m, "nlos_fraction": s.nlos_fraction, "exhaustive": s.exhaustive,
                       "positions": s.positions.tolist()} for s in self.steps],
            "timing_s": dict(self.timing_s),
        }

    def write_json(self, path: str | os.PathLike) -> None:
        write_text_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")


def format_placement(result: PlacementResult) -> str:
    """The ``toa5g place`` report: one row per N (chosen bound, the deployment's own first N, the change, how the
    set was found) and the chosen positions."""
    from toa5g import __version__

    f, d = result.flight, result.deployment
    base = d.name.split(":")[0]
    dropped = ", ".join(f"{v} {k}" for k, v in result.dropped.items() if v) or "none"
    nlos = "dropped" if math.isinf(result.nlos_sigma_m) else f"σ={result.nlos_sigma_m:.1f} m"
    method = f"beam {result.beam_width}" + (f" + swaps of {result.refine}" if result.swap else "")
    lines = [
        f"toa5g {__version__} place: {f.name} ({f.duration_s:.1f} s, {len(f.t)} IMU ticks, {len(f.t_epoch)} ToA "
        f"epochs at {f.rate_hz:g} Hz) | {d.name} | {d.scenario} | {d.radio.model} σ={result.sigma_m:.3f} m"
        + (f" | NLOS links {nlos}" if d.obstacles else ""),
        f"  candidates: {result.candidate_source}, {len(result.candidates)} usable (dropped: {dropped}) | search "
        f"{result.timing_s['search']:.1f} s, total {sum(result.timing_s.values()):.1f} s",
        f"  {'N':>2}  {'placed bound [m]':>16}  {base + ':N bound [m]':>18}  {'change':>8}  search",
    ]
    for s in result.steps:
        baseline = "–" if s.baseline_m is None else f"{s.baseline_m:.4f}"
        change = "" if s.gain is None else f"{-100 * s.gain:+.1f} %"
        how = f"all {math.comb(len(result.candidates), s.n)} sets" if s.exhaustive else method
        lines.append(f"  {s.n:>2}  {s.bound_m:>16.4f}  {baseline:>18}  {change:>8}  {how}"
                     + (f" | NLOS {100 * s.nlos_fraction:.0f} % of links" if d.obstacles else ""))
    lines.append("  chosen positions [m]:")
    for s in result.steps:
        pos = "  ".join(f"P{k + 1} ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" for k, p in enumerate(s.positions))
        lines.append(f"  {s.n:>2}: {pos}")
    return "\n".join(lines)


# -- the search ----------------------------------------------------------------------------------
def _flight_for(sequence: str | PlacementFlight, ground_truth: str | None, duration_s: float | None,
                rate_hz: float | None, default_rate_hz: float) -> PlacementFlight:
    if isinstance(sequence, PlacementFlight):
        if rate_hz is not None and rate_hz != sequence.rate_hz:
            raise ValueError(f"rate_hz={rate_hz:g} Hz, but the flight given has its ToA epochs at "
                             f"{sequence.rate_hz:g} Hz; make the flight with placement_flight(..., rate_hz=...)")
        return sequence
    return placement_flight(sequence, ground_truth, duration_s, default_rate_hz if rate_hz is None else rate_hz)


def deployment_bound(deployment: Deployment | str, sequence: str | PlacementFlight, n: int | None = None, *,
                     ground_truth: str | None = None, duration_s: float | None = None, rate_hz: float | None = None,
                     nlos_sigma_m: float | None = None, config: EskfConfig | None = None) -> float:
    """The filter RMS bound [m] of ``deployment``'s own first ``n`` base stations (default: all) along
    ``sequence`` (or a ``PlacementFlight``), each BS with its own scenario's sigma and NLOS links as in
    ``place_base_stations``."""
    deployment = get_deployment(deployment)
    if n is not None:
        deployment = deployment.first(n)
    flight = _flight_for(sequence, ground_truth, duration_s, rate_hz, deployment.radio.rate_hz)
    p_WA = deployment.p_WA
    los = np.array([los_range_sigma_m(deployment, s) for s in deployment.scenarios])
    sigma, _ = link_sigmas(deployment, flight, p_WA, los, nlos_sigma_m)
    return flight_bound(flight, p_WA, sigma, config)


def place_base_stations(deployment: Deployment | str,
                        candidates: str | os.PathLike | np.ndarray | Sequence[Sequence[float]],
                        n_bs: int, sequence: str | PlacementFlight, *, ground_truth: str | None = None,
                        duration_s: float | None = None, rate_hz: float | None = None, n_min: int | None = None,
                        swap: bool = True, beam_width: int = 8, refine: int = 3, exhaustive_sets: int = 20_000,
                        nlos_sigma_m: float | None = None, config: EskfConfig | None = None,
                        max_swaps: int = 100) -> PlacementResult:
    """Choose up to ``n_bs`` base-station positions among ``candidates`` that minimize the filter RMS bound along
    the reference flight of ``sequence`` (see the module docstring for the objective and the search).

    Args:
        deployment: the site (a Deployment, built-in name or file): room, obstacles, scenario, radio (range sigma,
            ToA rate) and NLOS model; its own base stations are only the comparison (``baseline_m``).
        candidates: mounting points: an (M, 3) array, ``"ceiling-grid"`` (``ceiling_grid`` of the room;
            ``"ceiling-grid:S"`` with spacing S m), a CSV file of x,y,z rows, or a deployment file whose base
            stations are the candidates. Points inside an obstacle, repeated points and points the flight passes
            within 1 cm of are dropped (``PlacementResult.dropped`` counts them).
        n_bs: the most base stations to place. n_min: the fewest reported (default: min(3, n_bs)).
        sequence: ``builtin:NAME``, a EuRoC folder or a trajectory file (or a ``PlacementFlight``);
            ground_truth, duration_s: as for ``toa5g replay``.
        rate_hz: the ToA rate (default: the deployment's).
        swap: after each greedy step, refine the best ``refine`` sets by swapping chosen for unchosen points
            while that lowers the bound.
        beam_width: how many of the best sets of N − 1 the greedy step grows (1: plain greedy forward selection).
        refine: how many of the best sets of the beam the swap passes refine at each N (more: better sets, slower).
        exhaustive_sets: where there are at most this many N-subsets of the candidates, score them all instead
            (the optimum among the candidates; 0: never). Scoring costs about 3 ms per set on a 2-minute flight
            at 5 Hz (one core), so the default 20 000 is about a minute.
        nlos_sigma_m: the sigma of an obstructed link (default ``nlos_range_sigma_m``; ``math.inf``: drop it).
        config: the IMU noise and prior of the bound (default: the ESKF's).
        max_swaps: the most swaps at each N.

    Raises:
        ValueError: bad candidates (none, NaN, wrong shape), n_bs < 1, or more BS than usable candidates.
    """
    timing: dict[str, float] = {}
    start = time.perf_counter()
    deployment = get_deployment(deployment)
    if isinstance(n_bs, bool) or not isinstance(n_bs, int | np.integer) or n_bs < 1:
        raise ValueError(f"n_bs must be an integer >= 1, got {n_bs!r}")
    if n_bs > MAX_BS:
        raise ValueError(f"n_bs={n_bs}: a deployment holds at most {MAX_BS} base stations")
    n_min = min(3, n_bs) if n_min is None else n_min
    if not 1 <= n_min <= n_bs:
        raise ValueError(f"n_min must be in 1..n_bs={n_bs}, got {n_min!r}")
    if isinstance(beam_width, bool) or not isinstance(beam_width, int | np.integer) or beam_width < 1:
        raise ValueError(f"beam_width must be an integer >= 1, got {beam_width!r}")
    if isinstance(refine, bool) or not isinstance(refine, int | np.integer) or refine < 1:
        raise ValueError(f"refine must be an integer >= 1, got {refine!r}")
    if isinstance(exhaustive_sets, bool) or not isinstance(exhaustive_sets, int | np.integer) or exhaustive_sets < 0:
        raise ValueError(f"exhaustive_sets must be an integer >= 0, got {exhaustive_sets!r}")
    if nlos_sigma_m is not None and not nlos_sigma_m > 0:
        raise ValueError(f"nlos_sigma_m must be > 0 m (inf: drop obstructed links) or None, got {nlos_sigma_m!r}")
    points, source = candidate_positions(candidates, deployment)

    dropped = {"inside obstacles": 0, "repeated": 0, "on the flight path": 0}
    inside = np.zeros(len(points), bool)
    for ob in deployment.obstacles:
        inside |= ob.contains(points)
    dropped["inside obstacles"] = int(inside.sum())
    points = points[~inside]
    _, first = np.unique(np.round(points, 6), axis=0, return_index=True)
    dropped["repeated"] = len(points) - len(first)
    points = points[np.sort(first)]
    flight = _flight_for(sequence, ground_truth, duration_s, rate_hz, deployment.radio.rate_hz)
    timing["flight"] = time.perf_counter() - start
    if len(points):
        near = np.min(np.linalg.norm(flight.p_epoch[:, None, :] - points[None], axis=2), axis=0) < MIN_DISTANCE_M
        dropped["on the flight path"] = int(near.sum())
        points = points[~near]
    if n_bs > len(points):
        reasons = ", ".join(f"{v} {k}" for k, v in dropped.items() if v)
        raise ValueError(f"n_bs={n_bs} but only {len(points)} usable candidate positions in {source}"
                         + (f" ({reasons} dropped)" if reasons else "") + "; give more candidates or a smaller N")

    start = time.perf_counter()
    sigma_los = los_range_sigma_m(deployment)
    sigma_nlos = nlos_range_sigma_m(deployment, sigma_los) if nlos_sigma_m is None else float(nlos_sigma_m)
    sigmas, blocked = link_sigmas(deployment, flight, points, np.full(len(points), sigma_los), sigma_nlos)
    info = link_information(flight, points, sigmas)  # (K, M, 3, 3)
    reduced = ReducedBound(flight, config)
    timing["reduce"] = time.perf_counter() - start

    start = time.perf_counter()
    found = _search(reduced, info, n_bs, n_min, swap, beam_width, refine, max_swaps, exhaustive_sets)
    timing["search"] = time.perf_counter() - start

    start = time.perf_counter()
    steps = []
    for n, chosen, value, exhaustive in found:
        idx = _prefix_order(reduced, info, chosen)
        baseline = None
        if n <= len(deployment.bs):
            baseline = deployment_bound(deployment, flight, n, nlos_sigma_m=nlos_sigma_m, config=config)
        steps.append(PlacementStep(n=n, indices=tuple(idx), positions=points[idx].copy(),
                                   bound_m=flight_bound(flight, points[idx], sigmas[:, idx], config),
                                   search_bound_m=value, baseline_m=baseline, exhaustive=exhaustive,
                                   nlos_fraction=float(np.mean(blocked[:, idx]))))
    timing["verify"] = time.perf_counter() - start
    return PlacementResult(deployment=deployment, flight=flight, candidates=points, candidate_source=source,
                           dropped=dropped, sigma_m=sigma_los, nlos_sigma_m=sigma_nlos, swap=swap,
                           beam_width=beam_width, refine=refine,
                           steps=tuple(steps), timing_s=timing)


def _score(reduced: ReducedBound, info: np.ndarray, sets: np.ndarray) -> np.ndarray:
    """(B,) the bound of each candidate set (rows of ``sets``, (B, n) candidate indices)."""
    out = np.empty(len(sets))
    for lo in range(0, len(sets), SCORE_BATCH):
        chunk = sets[lo:lo + SCORE_BATCH]
        out[lo:lo + len(chunk)] = reduced.rms(info[:, chunk].sum(axis=2))
    return out


def _search(reduced: ReducedBound, info: np.ndarray, n_bs: int, n_min: int, swap: bool, beam_width: int,
            refine: int, max_swaps: int, exhaustive_sets: int) -> list[tuple[int, tuple[int, ...], float, bool]]:
    """Greedy forward selection over a beam of sets, with swap passes (or every set, where there are at most
    ``exhaustive_sets``): [(n, chosen indices, bound, exhaustive)] for n_min..n_bs."""
    n_cand = info.shape[1]
    beam: list[tuple[tuple[int, ...], float]] = [((), math.inf)]
    found = []
    for n in range(1, n_bs + 1):
        exhaustive = math.comb(n_cand, n) <= exhaustive_sets
        if exhaustive:
            sets = list(itertools.combinations(range(n_cand), n))
        else:
            grown: dict[tuple[int, ...], None] = {}
            for s, _ in beam:
                for c in range(n_cand):
                    if c not in s:
                        grown.setdefault(tuple(sorted((*s, c))), None)
            sets = list(grown)
        values = _score(reduced, info, np.array(sets, int))
        order = np.argsort(values, kind="stable")[:beam_width]
        beam = [(sets[i], float(values[i])) for i in order]
        if swap and n > 1 and not exhaustive:
            merged = dict(beam)
            merged.update(_descend(reduced, info, s, v, max_swaps) for s, v in beam[:refine])
            beam = sorted(merged.items(), key=lambda item: item[1])[:beam_width]
        if n >= n_min:
            found.append((n, *beam[0], exhaustive))
    return found


def _prefix_order(reduced: ReducedBound, info: np.ndarray, chosen: tuple[int, ...]) -> list[int]:
    """The chosen set in greedy order within itself: each prefix adds the member that lowers its bound most (so
    that the first K of a written deployment, ``NAME:K``, are a good K-set)."""
    order: list[int] = []
    rest = list(chosen)
    while rest:
        values = _score(reduced, info, np.array([[*order, c] for c in rest], int))
        order.append(rest.pop(int(np.argmin(values))))
    return order


def _descend(reduced: ReducedBound, info: np.ndarray, chosen: tuple[int, ...], current: float,
             max_swaps: int) -> tuple[tuple[int, ...], float]:
    """Swap chosen for unchosen candidates, the best swap first, while that lowers the bound."""
    n, n_cand = len(chosen), info.shape[1]
    for _ in range(max_swaps):
        pool = np.array([c for c in range(n_cand) if c not in chosen], int)
        if not len(pool):
            break
        sets = np.repeat(np.array(chosen, int)[None], n * len(pool), axis=0)
        sets[np.arange(len(sets)), np.repeat(np.arange(n), len(pool))] = np.tile(pool, n)
        values = _score(reduced, info, sets)
        best = int(np.argmin(values))
        if not values[best] < current * (1.0 - 1e-9):
            break
        chosen, current = tuple(sorted(int(c) for c in sets[best])), float(values[best])
    return chosen, current
