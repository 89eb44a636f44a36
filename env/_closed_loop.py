"""Closed-loop experiments flown by the built-in geometric controller (setpoint action 0).

``fly_hover(...)`` holds the target of ``ToA5GHover-v0`` from a seeded random start; ``fly_track(...)``
follows the reference of ``ToA5GTrack-v0`` (built-in or a EuRoC ground truth); ``fly_hovers`` / ``fly_tracks``
fly many seeds at once in the batched vector env, with the same rows. All score a flight the same way: RMS / max
distance to where the vehicle should be (over the whole flight and after ``settle_s``) and the estimator's ATE
over the flight.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import InitVar, dataclass
from typing import Any

import numpy as np

from toa5g.estimators import ate
from toa5g.radio import Deployment, get_deployment

from ._control import GeometricGains
from ._dynamics import DynamicsConfig
from ._gym import ToA5GHoverEnv, ToA5GTrackEnv
from ._replay import _shorthand_properties, deployment_summary, link_summary


@dataclass(frozen=True, kw_only=True)
class HoverConfig:
    """One closed-loop hover flight (the fields are ``ToA5GHover-v0`` kwargs, plus the scoring window).

    Args:
        estimator: registered estimator name (``truth`` flies on the true state).
        deployment: the site and its radio chain (a ``Deployment``, a built-in name or a file; as in the replay).
        scenario, bs, radio, detector: shorthands over the deployment, as in ``ReplayConfig`` (not stored).
        duration_s: flight time [s]; control_hz: controller rate (divides the 1 kHz physics rate).
        target: (3,) hover point in W [m]; start_offset_m: half-width of the uniform start offset [m].
        settle_s: the first seconds are left out of ``rms_pos_err_settled_m`` (the start transient).
        vibration: rotor vibration in the IMU model. seed: the episode seed.
        estimator_options: keyword options for the estimator's factory (``--option`` on the CLI).
        measurement: what the ranges measure (``toa``, ``pseudorange``, ``tdoa``, ``rtt``; see ``ReplayConfig``).
    """

    estimator: str = "eskf"
    deployment: Deployment | str = "paper"
    duration_s: float = 30.0
    control_hz: float = 100.0
    target: tuple[float, float, float] = (0.0, 0.0, 1.0)
    start_offset_m: float = 0.3
    settle_s: float = 5.0
    vibration: bool = True
    seed: int = 0
    estimator_options: dict[str, Any] | None = None
    measurement: str = "toa"
    scenario: InitVar[str | None] = None
    bs: InitVar[int | None] = None
    radio: InitVar[str | None] = None
    detector: InitVar[str | None] = None

    def __post_init__(self, scenario, bs, radio, detector) -> None:
        site = get_deployment(self.deployment).with_radio(scenario=scenario, bs=bs, model=radio, detector=detector)
        object.__setattr__(self, "deployment", site)


_shorthand_properties(HoverConfig, ("scenario", "bs", "radio", "detector"))


@dataclass(frozen=True, kw_only=True)
class TrackConfig(HoverConfig):
    """One closed-loop tracking flight (``ToA5GTrack-v0``): the hover fields plus the reference.

    Args:
        reference: ``builtin:NAME`` or a EuRoC ASL folder. ground_truth: a ground-truth file for the folder.
        duration_s: flight time [s]; None: the whole reference. (``target`` is not used.)
    """

    reference: str = "builtin:lissajous"
    ground_truth: str | None = None
    duration_s: float | None = None


def _env_kwargs(config: HoverConfig, dynamics: DynamicsConfig | None, gains: GeometricGains | None,
                record_path: str | os.PathLike | None, export_dir: str | os.PathLike | None = None) -> dict:
    return dict(estimator=config.estimator, deployment=config.deployment,
                control_hz=config.control_hz, start_offset_m=config.start_offset_m, vibration=config.vibration,
                dynamics=dynamics, gains=gains, record_path=record_path, estimator_options=config.estimator_options,
                export_dir=export_dir, measurement=config.measurement)


_BAR = "{desc}: {n:.0f}/{total:.0f} s simulated |{bar}| {elapsed}<{remaining}"


def fly_hover(config: HoverConfig = HoverConfig(), dynamics: DynamicsConfig | None = None,
              gains: GeometricGains | None = None, record_path: str | os.PathLike | None = None,
              progress: bool = False, plot_path: str | os.PathLike | None = None,
              export_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Fly one hover episode with the geometric controller and score it (see the module docstring).

    ``record_path``: also write the flight as a Rerun recording (``.rrd``). ``progress``: a bar with ETA on stderr
    (in a terminal). ``plot_path``: also draw the flight there (PNG: path, height, estimate and tracking errors with
    the filter's 3σ band, range errors per BS). ``export_dir``: also export the flight's streams there (IMU, ranges,
    truth, estimate: ``toa5g.env.export_run``), so another estimator can run on exactly them.
    """
    wall0 = time.perf_counter()
    env = ToA5GHoverEnv(episode_s=config.duration_s, target=config.target,
                        **_env_kwargs(config, dynamics, gains, record_path, export_dir))
    return _fly(env, config, gains, wall0, progress, plot_path)


def fly_track(config: TrackConfig = TrackConfig(), dynamics: DynamicsConfig | None = None,
              gains: GeometricGains | None = None, record_path: str | os.PathLike | None = None,
              progress: bool = False, plot_path: str | os.PathLike | None = None,
              export_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Fly one tracking episode with the geometric controller and score it (see the module docstring).

    ``record_path``, ``progress``, ``plot_path``, ``export_dir``: as for ``fly_hover``.
    """
    wall0 = time.perf_counter()
    env = ToA5GTrackEnv(reference=config.reference, ground_truth=config.ground_truth, episode_s=config.duration_s,
                        **_env_kwargs(config, dynamics, gains, record_path, export_dir))
    return {"reference": config.reference, **_fly(env, config, gains, wall0, progress, plot_path)}


def fly_hovers(config: HoverConfig, seeds: list[int], dynamics: DynamicsConfig | None = None,
               gains: GeometricGains | None = None) -> list[dict[str, Any]]:
    """``fly_hover`` of ``config`` for each seed in ``seeds``, all at once in the batched vector env
    (``ToA5GVectorEnv``): the same rows, bit for bit, except ``wall_s`` (the batch's wall time shared out)."""
    from ._vector import ToA5GVectorEnv

    wall0 = time.perf_counter()
    envs = ToA5GVectorEnv(len(seeds), "hover", episode_s=config.duration_s, target=config.target,
                          **_env_kwargs(config, dynamics, gains, None))
    return _fly_many(envs, [dataclasses.replace(config, seed=seed) for seed in seeds], gains, wall0)


def fly_tracks(config: TrackConfig, seeds: list[int], dynamics: DynamicsConfig | None = None,
               gains: GeometricGains | None = None) -> list[dict[str, Any]]:
    """``fly_track`` for each seed in ``seeds``, all at once (as ``fly_hovers``)."""
    from ._vector import ToA5GVectorEnv

    wall0 = time.perf_counter()
    envs = ToA5GVectorEnv(len(seeds), "track", reference=config.reference, ground_truth=config.ground_truth,
                          episode_s=config.duration_s, **_env_kwargs(config, dynamics, gains, None))
    rows = _fly_many(envs, [dataclasses.replace(config, seed=seed) for seed in seeds], gains, wall0)
    return [{"reference": config.reference, **row} for row in rows]


def _fly_many(envs, configs: list[HoverConfig], gains: GeometricGains | None, wall0: float) -> list[dict[str, Any]]:
    """Every vehicle's first episode, scored as ``_fly`` scores one (they fly on while the others finish)."""
    n = len(configs)
    envs.reset(seed=[c.seed for c in configs])
    hold = np.zeros((n, 4), dtype=np.float32)
    flights = [_Flight() for _ in range(n)]
    live = np.ones(n, bool)
    while live.any():
        _, _, terminated, truncated, info = envs.step(hold)
        for i in np.flatnonzero(live).tolist():
            vehicle = envs.vehicles[i]
            flights[i].add(info["truth"]["p_WB"][i], info["estimate"]["p_WB"][i],
                           vehicle.reference(float(info["t"][i]))[0], float(info["t"][i]),
                           float(info["position_sigma_m"][i]), vehicle.last_ranges, vehicle.last_true_ranges_m)
            if terminated[i] or truncated[i]:
                flights[i].reason, live[i] = info["reason"][i], False
    envs.close()
    wall = (time.perf_counter() - wall0) / n
    return [_score(config, gains, flight, wall) for config, flight in zip(configs, flights, strict=True)]


@dataclass
class _Flight:
    """One flight's per-step records, for scoring."""

    true_p: list = dataclasses.field(default_factory=list)
    est_p: list = dataclasses.field(default_factory=list)
    ref_p: list = dataclasses.field(default_factory=list)
    t: list = dataclasses.field(default_factory=list)
    sigma: list = dataclasses.field(default_factory=list)
    ranges: list = dataclasses.field(default_factory=list)
    true_m: list = dataclasses.field(default_factory=list)
    reason: str = ""

    def add(self, true_p, est_p, ref_p, t: float, sigma: float, ranges: list, true_m: list) -> None:
        self.true_p.append(true_p)
        self.est_p.append(est_p)
        self.ref_p.append(ref_p)
        self.t.append(t)
        self.sigma.append(sigma)
        self.ranges += ranges
        self.true_m += true_m


def _fly(env: ToA5GHoverEnv, config: HoverConfig, gains: GeometricGains | None, wall0: float,
         progress: bool = False, plot_path: str | os.PathLike | None = None) -> dict[str, Any]:
    from toa5g import progress_bar

    _, info = env.reset(seed=config.seed)
    bar = progress_bar(env.max_episode_steps / env.control_hz, "flight", "s", progress, bar_format=_BAR)
    hold = np.zeros(4, dtype=np.float32)
    flight = _Flight()
    while True:
        _, _, terminated, truncated, info = env.step(hold)
        flight.add(info["truth"]["p_WB"], info["estimate"]["p_WB"], env.reference(info["t"])[0], info["t"],
                   info["position_sigma_m"], env.unwrapped.last_ranges, env.unwrapped.last_true_ranges_m)
        if len(flight.t) % 100 == 0:
            bar.update(100 / env.control_hz)
        if terminated or truncated:
            flight.reason = info["reason"]
            break
    bar.close()
    env.close()
    if plot_path is not None:
        _plot_flight(plot_path, env, config, np.array(flight.t), np.array(flight.est_p), np.array(flight.true_p),
                     np.array(flight.ref_p), np.array(flight.sigma), flight.ranges, np.array(flight.true_m, float))
    return _score(config, gains, flight, time.perf_counter() - wall0)


def _score(config: HoverConfig, gains: GeometricGains | None, flight: _Flight, wall_s: float) -> dict[str, Any]:
    """A flight's row: RMS / max distance to the reference (over the flight and after ``settle_s``), the estimator's
    ATE, the links' summary."""
    true_p, est_p, reason, ranges, true_m = (np.array(flight.true_p), np.array(flight.est_p), flight.reason,
                                             flight.ranges, flight.true_m)
    err = np.linalg.norm(true_p - np.array(flight.ref_p), axis=1)
    settled = err[round(config.settle_s * config.control_hz):]
    finite = np.all(np.isfinite(est_p), axis=1)
    site = config.deployment
    return {
        "estimator": config.estimator, "deployment": deployment_summary(site), "scenario": site.scenario,
        "bs": len(site.bs), "radio": site.radio.model,
        "detector": site.radio.detector if site.radio.model == "signal" else None,
        "seed": config.seed, "measurement": config.measurement, "estimator_options": config.estimator_options or {},
        "gains": dataclasses.asdict(gains or GeometricGains()),
        "rms_pos_err_m": float(np.sqrt(np.mean(err ** 2))), "max_pos_err_m": float(err.max()),
        "rms_pos_err_settled_m": float(np.sqrt(np.mean(settled ** 2))) if settled.size else None,
        "ate_m": ate(est_p[finite], true_p[finite]) if finite.any() else None,
        "terminated": bool(reason), "reason": reason, "sim_s": len(err) / config.control_hz,
        **link_summary(ranges, np.array(true_m, float), len(site.bs)),
        "wall_s": wall_s,
    }


def _plot_flight(path, env: ToA5GHoverEnv, config: HoverConfig, t: np.ndarray, est_p: np.ndarray,
                 true_p: np.ndarray, ref_p: np.ndarray, sigma: np.ndarray, ranges: list, true_m: np.ndarray) -> None:
    from toa5g._figures import range_errors, write_run_figure

    site = config.deployment
    kind = "track" if isinstance(env, ToA5GTrackEnv) else "hover"
    title = f"{kind}, {site.name}, {site.scenario}, {len(site.bs)} BS, {site.radio.model}"
    write_run_figure(path, title, t, est_p, true_p, sigma, p_ref=ref_p, ranges=range_errors(ranges, true_m),
                     estimator=config.estimator)


def format_flights(rows: list[dict[str, Any]], title: str) -> str:
    """A Markdown table of ``fly_hover``/``fly_track`` results (one row per flight) under ``# title``."""
    lines = [f"# {title}",
             "| deployment | scenario | estimator | seed | flown [s] | RMS error after settle [m] | max [m] | "
             "estimator ATE [m] | "
             "terminated | sim s / wall s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        settled = "–" if r["rms_pos_err_settled_m"] is None else f"{r['rms_pos_err_settled_m']:.3f}"
        ate_m = "–" if r["ate_m"] is None else f"{r['ate_m']:.3f}"
        lines.append(f"| {r['deployment']['name']} | {r['scenario']} | {r['estimator']} | {r['seed']} | "
                     f"{r['sim_s']:.1f} | {settled} | "
                     f"{r['max_pos_err_m']:.3f} | {ate_m} | {r['reason'] or 'no'} | {r['sim_s'] / r['wall_s']:.1f} |")
    return "\n".join(lines)
