"""The sweep report's figures (matplotlib, Agg, PNG): trajectories, ATE vs BS count, error CDFs."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toa5g._store import load_arrays

if TYPE_CHECKING:
    from toa5g.report import Row

COLORS = {"truth": "black", "graph": "tab:blue", "eskf": "tab:orange"}


def _figure(n_rows: int, n_cols: int, size: tuple[float, float]):
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(n_rows, n_cols, squeeze=False)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", str(text)).strip("_").lower()


def _figure_path(folder: Path, *parts: str) -> Path:
    """``folder/<slug>_<slug>....png``: every part from a record is slugged, so no record can name a file elsewhere."""
    return folder / ("_".join(_slug(p) for p in parts if _slug(p)) + ".png")


def _suffix(setups: list[str], setup: str) -> str:
    return "" if len(setups) == 1 else f"_{setups.index(setup) + 1}"


def write_figures(folder: Path, rows: list[Row]) -> list[Path]:
    """Every figure for the rows of a sweep folder; returns the files written."""
    setups = sorted({r.setup for r in rows})
    out = []
    for setup in setups:
        sub = [r for r in rows if r.setup == setup]
        suffix = _suffix(setups, setup)
        out += _trajectories(folder, sub, suffix)
        out.append(_ate_vs_bs(folder, sub, setup, suffix))
        out.append(_error_cdfs(folder, sub, setup, suffix))
    return out


def _color(estimator: str, i: int) -> str:
    return COLORS.get(estimator, f"C{i + 2}")


def _trajectories(folder: Path, rows: list[Row], suffix: str) -> list[Path]:
    """The paper's trajectory figure: xy and z(t), truth and each estimator, per sequence and scenario,
    at the largest BS count of the sweep and the lowest seed."""
    written = []
    for seq, scenario in sorted({(r.sequence, r.scenario) for r in rows}):
        group = [r for r in rows if r.sequence == seq and r.scenario == scenario]
        bs = max(r.bs for r in group)
        fig, ax = _figure(1, 2, (11, 4.2))
        truth_drawn = False
        for i, r in enumerate(sorted((r for r in group if r.bs == bs), key=lambda r: r.estimator)):
            first = int(np.argmin(r.seeds))
            arrays = load_arrays(folder, r.run_ids[first])
            if arrays is None:
                continue
            t, p, p_ref = (arrays[f"{k}_{r.evaluated}"] for k in ("t", "p", "p_ref"))
            if not truth_drawn:
                ax[0, 0].plot(p_ref[:, 0], p_ref[:, 1], color="black", lw=1.2, label="ground truth")
                ax[0, 1].plot(t - t[0], p_ref[:, 2], color="black", lw=1.2, label="ground truth")
                truth_drawn = True
            label = f"{r.estimator} ({r.evaluated}), seed {r.seeds[first]}, ATE {r.values['ate'][first]:.3f} m"
            ax[0, 0].plot(p[:, 0], p[:, 1], color=_color(r.estimator, i), lw=0.9, label=label)
            ax[0, 1].plot(t - t[0], p[:, 2], color=_color(r.estimator, i), lw=0.9, label=label)
        if not truth_drawn:
            continue
        ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title=f"{seq}, {scenario}, {bs} BS: xy")
        ax[0, 1].set(xlabel="t [s]", ylabel="z [m]", title="height")
        ax[0, 0].legend(fontsize=7)
        path = _figure_path(folder, "trajectory", seq, scenario, suffix)
        fig.savefig(path, dpi=110)
        written.append(path)
    return written


def _ate_vs_bs(folder: Path, rows: list[Row], setup: str, suffix: str) -> Path:
    """ATE against the BS count: one panel per sequence (rows) and scenario (columns); ours with the
    seed std as error bars, the paper's dashed."""
    seqs = sorted({r.sequence for r in rows})
    scenarios = sorted({r.scenario for r in rows})
    fig, ax = _figure(len(seqs), len(scenarios), (3.6 * len(scenarios), 2.8 * len(seqs)))
    for a, seq in enumerate(seqs):
        for b, scenario in enumerate(scenarios):
            panel = ax[a, b]
            group = [r for r in rows if r.sequence == seq and r.scenario == scenario]
            for i, est in enumerate(sorted({r.estimator for r in group})):
                line = sorted((r for r in group if r.estimator == est), key=lambda r: r.bs)
                bs = [r.bs for r in line]
                panel.errorbar(bs, [r.mean("ate") for r in line], yerr=[r.std("ate") or 0.0 for r in line],
                               color=_color(est, i), marker="o", ms=3, capsize=2, label=f"{est} (ours)")
                paper = [(r.bs, r.paper["ate"]) for r in line if r.paper]
                if paper:
                    panel.plot(*zip(*paper, strict=True), color=_color(est, i), ls="--", marker="x", ms=4,
                               label=f"{est} (paper)")
            panel.set(yscale="log", xlabel="BS", ylabel="ATE [m]", title=f"{seq}, {scenario}")
            panel.set_xticks(sorted({r.bs for r in group}))
            panel.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(f"ATE vs BS count: {setup}", fontsize=9)
    path = _figure_path(folder, "ate_vs_bs", suffix)
    fig.savefig(path, dpi=110)
    return path


def _error_cdfs(folder: Path, rows: list[Row], setup: str, suffix: str) -> Path:
    """CDF of the position error per scenario (panels), per estimator and BS count, pooled over
    sequences and seeds (20 Hz samples of each run's scored track)."""
    scenarios = sorted({r.scenario for r in rows})
    fig, ax = _figure(1, len(scenarios), (4.2 * len(scenarios), 3.4))
    for b, scenario in enumerate(scenarios):
        panel = ax[0, b]
        group = [r for r in rows if r.scenario == scenario]
        ests = sorted({r.estimator for r in group})
        all_bs = sorted({r.bs for r in group})
        for i, est in enumerate(ests):
            for j, bs in enumerate(all_bs):
                errors = []
                for r in group:
                    if r.estimator == est and r.bs == bs:
                        for run_id in r.run_ids:
                            arrays = load_arrays(folder, run_id)
                            if arrays is not None:
                                errors.append(arrays[f"err_{r.evaluated}"])
                if not errors:
                    continue
                e = np.sort(np.concatenate(errors))
                panel.plot(e, np.arange(1, e.size + 1) / e.size, color=_color(est, i),
                           alpha=0.35 + 0.65 * (j + 1) / len(all_bs), lw=1, label=f"{est}, {bs} BS")
        panel.set(xscale="log", xlabel="position error [m]", ylabel="fraction of time", title=scenario, ylim=(0, 1))
        panel.grid(alpha=0.3)
        panel.legend(fontsize=6)
    fig.suptitle(f"Position error CDF: {setup}", fontsize=9)
    path = _figure_path(folder, "error_cdf", suffix)
    fig.savefig(path, dpi=110)
    return path


def range_errors(ranges: list, true_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(t, BS index, measured − true distance) of each range, the ``ranges`` panel of ``write_run_figure``; None
    without ranges or true distances."""
    if not ranges or true_m is None:
        return None
    return (np.array([z.t for z in ranges]), np.array([z.bs_id for z in ranges]),
            np.array([z.range for z in ranges]) - np.asarray(true_m, float))


def write_run_figure(path: str | Path, title: str, t: np.ndarray, p_est: np.ndarray, p_true: np.ndarray,
                     sigma_m: np.ndarray | None = None, p_ref: np.ndarray | None = None,
                     smoothed: tuple[np.ndarray, np.ndarray] | None = None,
                     ranges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, estimator: str = "estimate",
                     ) -> Path:
    """One run's picture (``--plot`` of replay, hover and track), in the sweep figures' style, four panels: the
    path in xy and z(t) (truth black; a closed loop's commanded reference dashed grey; the estimate, and the
    smoothed track when there is one), the position error |p̂ − p| over time with the filter's own 3σ band
    (3·√trace P_pos; none for an estimator without a covariance), and each BS's range error (measured − true
    distance) over time.

    Args:
        t (N,), p_est (N, 3), p_true (N, 3): the estimate and the truth at the same times [s, m].
        sigma_m (N,): √trace of the position covariance (0 or NaN: none). p_ref (N, 3): the reference flown to.
        smoothed: (t_s, p_s) of the smoothed track. ranges: (t (M,), bs index (M,), error (M,)) [s, -, m].
    """
    path = Path(path)
    fig, ax = _figure(2, 2, (11, 7.5))
    color = _color(estimator, 0)
    t0 = float(t[0]) if len(t) else 0.0
    xy, z, err_ax, rng_ax = ax[0, 0], ax[0, 1], ax[1, 0], ax[1, 1]
    if p_ref is not None:
        still = len(p_ref) and float(np.ptp(p_ref, axis=0).max()) < 1e-9  # a hover target: a point, marked
        xy.plot(p_ref[:, 0], p_ref[:, 1], color="0.55", lw=1.0, ls="--", marker="x" if still else None, ms=9,
                markevery=[0] if still else None, label="target" if still else "reference")
        z.plot(t - t0, p_ref[:, 2], color="0.55", lw=1.0, ls="--", label="reference")
    xy.plot(p_true[:, 0], p_true[:, 1], color="black", lw=1.2, label="truth")
    z.plot(t - t0, p_true[:, 2], color="black", lw=1.2, label="truth")
    xy.plot(p_est[:, 0], p_est[:, 1], color=color, lw=0.9, label=estimator)
    z.plot(t - t0, p_est[:, 2], color=color, lw=0.9, label=estimator)
    err = np.linalg.norm(p_est - p_true, axis=1)
    err_ax.plot(t - t0, err, color=color, lw=0.9, label=f"{estimator}: RMS {np.sqrt(np.nanmean(err ** 2)):.3f} m")
    if smoothed is not None:
        t_s, p_s = smoothed
        xy.plot(p_s[:, 0], p_s[:, 1], color="tab:green", lw=0.9, label="smoothed")
        z.plot(t_s - t0, p_s[:, 2], color="tab:green", lw=0.9, label="smoothed")
        truth_s = np.column_stack([np.interp(t_s, t, p_true[:, i]) for i in range(3)])
        err_s = np.linalg.norm(p_s - truth_s, axis=1)
        err_ax.plot(t_s - t0, err_s, color="tab:green", lw=0.9,
                    label=f"smoothed: RMS {np.sqrt(np.nanmean(err_s ** 2)):.3f} m")
    if sigma_m is not None and np.nanmax(np.nan_to_num(sigma_m)) > 0:
        err_ax.fill_between(t - t0, 0.0, 3.0 * sigma_m, color=color, alpha=0.18, lw=0, label="3σ (the filter's)")
    if p_ref is not None:
        track = np.linalg.norm(p_true - p_ref, axis=1)
        err_ax.plot(t - t0, track, color="black", lw=0.8, label=f"tracking: RMS {np.sqrt(np.mean(track ** 2)):.3f} m")
    if ranges is not None and len(ranges[0]):
        t_r, bs, e_r = ranges
        for k in np.unique(bs):
            sel = bs == k
            rng_ax.plot(t_r[sel] - t0, e_r[sel], ".", ms=2.0, color=f"C{int(k) % 10}",
                        label=f"BS{int(k) + 1}: RMS {np.sqrt(np.mean(e_r[sel] ** 2)):.3f} m")
        lo, hi = np.percentile(e_r, [0.5, 99.5])
        pad = 0.2 * max(hi - lo, 1e-3)
        rng_ax.set_ylim(lo - pad, hi + pad)  # the bulk; outliers beyond are counted in the title
        outside = int(np.sum((e_r < lo - pad) | (e_r > hi + pad)))
        rng_ax.set_title("range error (measured − true distance)" + (f", {outside} off the scale" if outside
                                                                      else ""))
        rng_ax.legend(fontsize=7, markerscale=4, loc="upper right")
    else:
        rng_ax.set_title("no ranges")
    xy.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title=f"{title}: xy")
    z.set(xlabel="t [s]", ylabel="z [m]", title="height")
    err_ax.set(xlabel="t [s]", ylabel="[m]", title="position error", ylim=(0, None))
    rng_ax.set(xlabel="t [s]", ylabel="[m]")
    xy.legend(fontsize=7)
    err_ax.legend(fontsize=7, loc="upper right")
    fig.savefig(path, dpi=110)
    return path
