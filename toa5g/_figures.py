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
