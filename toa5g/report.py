"""Sweep reports: the paper's tables with our numbers beside its own, timing, bounds and figures.

    toa5g report results/paper          # report.md, table.csv, timing.csv, *.png in that folder

Each estimator is scored as the paper scores its approach: the ESKF (and every filter) by its online
estimate, the graph by its final smoothed trajectory (``evaluate="paper"``); ``online`` or ``smoothed``
score every estimator the same way. Over several seeds a cell is the mean, with the sample standard
deviation and a 95 % Student-t confidence interval of the mean for the ATE.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from toa5g._store import RECORDS, latest_records, load_arrays, read_records
from toa5g.sweep import PAPER_NAMES, RunSpec, sequence_name

PAPER_SCENARIO_NAMES = {"industrial": "QuaDRiGa-Industrial-LOS", "3gpp": "3GPP-38.901-Indoor-LOS",
                        "mmmagic": "mmMAGIC-Indoor-LOS"}
PAPER_APPROACH = {"graph": "graph", "eskf": "eskf", "eskf-paper": "eskf"}
METRICS = ("ate", "ex", "ey", "ez", "rpe_t", "rpe_r")
HEADERS = {"ate": "ATE (m)", "ex": "E_X (m)", "ey": "E_Y (m)", "ez": "E_Z (m)", "rpe_t": "RPE_T (m)",
           "rpe_r": "RPE_R (deg)"}
PAPER_COLUMNS = {"ate": "ate_m", "ex": "ex_m", "ey": "ey_m", "ez": "ez_m", "rpe_t": "rpe_t_m", "rpe_r": "rpe_r_deg"}
EVALUATIONS = ("paper", "online", "smoothed")


def _paper_csv(path: str | os.PathLike | None, packaged: str) -> str:
    """The text of a paper table: ``path``, or the packaged copy ``toa5g/paper/<packaged>``."""
    return Path(path).read_text() if path else (files("toa5g") / "paper" / packaged).read_text()


def paper_results(path: str | os.PathLike | None = None) -> dict[tuple[str, str, str, int], dict[str, float]]:
    """The paper's result rows, (dataset, scenario, approach, BS) → metric → value (default: the packaged copy)."""
    text = _paper_csv(path, "results.csv")
    out = {}
    for r in csv.DictReader(io.StringIO(text)):
        out[(r["dataset"], r["scenario"], r["approach"], int(r["bs_num"]))] = {
            m: float(r[c]) for m, c in PAPER_COLUMNS.items()}
    return out


def paper_timing(path: str | os.PathLike | None = None) -> dict[tuple[str, str], dict[str, float]]:
    """The paper's timing table, (method, statistic) → dataset → ms (default: the packaged copy)."""
    text = _paper_csv(path, "timing.csv")
    return {(r.pop("method"), r.pop("statistic")): {k: float(v) for k, v in r.items()}
            for r in csv.DictReader(io.StringIO(text))}


def _evaluated(estimator: str, evaluate: str, summary: dict[str, Any]) -> str:
    want = ("smoothed" if estimator == "graph" else "online") if evaluate == "paper" else evaluate
    return want if want == "online" or summary.get("smoothed") else "online"


def deployment_label(spec: dict[str, Any], summary: dict[str, Any] | None = None) -> str:
    """The deployment of a run as the report names it: a built-in by its name ("paper" for the paper's site), a
    file by its deployment name and content hash (two files of one name, or a file called paper, stay apart)."""
    dep = spec.get("deployment", "paper")
    if not Path(dep).suffix:
        return dep.split(":")[0]
    site = (summary or {}).get("deployment") or {}
    return f"{site.get('name', Path(dep).stem)}#{site.get('hash', '?')[:6]}"


def setup_label(spec: dict[str, Any], summary: dict[str, Any] | None = None) -> str:
    """What a run shares with its row's other runs besides the grid position: deployment, IMU, radio, measurement,
    options."""
    site = deployment_label(spec, summary)
    prefix = "" if site == "paper" else f"{site}: "
    radio = spec["radio"] + (f"/{spec['detector']}/{Path(spec['channel']).stem}" if spec["radio"] == "signal" else "")
    if spec.get("measurement", "toa") != "toa":
        radio += f" {spec['measurement']}"
    opts = " ".join(f"{k}={v}" for k, v in sorted(spec["options"].items()))
    return f"{prefix}{spec['imu']} IMU, {radio}" + (f", {opts}" if opts else "") + (
        f", first {spec['duration_s']:g} s" if spec.get("duration_s") else "")


@dataclass
class Row:
    """One row of the paper's layout: a (sequence, scenario, estimator, BS, setup) over its seeds."""

    sequence: str
    scenario: str
    estimator: str
    bs: int
    setup: str
    evaluated: str
    values: dict[str, list[float]] = field(default_factory=dict)  # metric → one value per seed
    run_ids: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    paper: dict[str, float] | None = None

    @property
    def dataset(self) -> str:
        return PAPER_NAMES.get(self.sequence, self.sequence)

    def _known(self, metric: str) -> list[float]:
        """The seeds' values of ``metric`` that exist (a run without a smoother has no smoothed ATE)."""
        return [x for x in self.values.get(metric, []) if x is not None]

    def mean(self, metric: str) -> float | None:
        v = self._known(metric)
        return float(np.mean(v)) if v else None

    def std(self, metric: str) -> float | None:
        v = self._known(metric)
        return float(np.std(v, ddof=1)) if len(v) > 1 else None

    def ci95(self, metric: str) -> tuple[float, float] | None:
        """95 % confidence interval of the mean over seeds (Student t), None with one seed."""
        from scipy.stats import t as student_t

        n, mean, std = len(self._known(metric)), self.mean(metric), self.std(metric)
        if n < 2:
            return None
        half = float(student_t.ppf(0.975, n - 1) * std / np.sqrt(n))
        return mean - half, mean + half

    def ratio(self, metric: str) -> float | None:
        ours, theirs = self.mean(metric), (self.paper or {}).get(metric)
        return None if ours is None or not theirs else ours / theirs


def build_rows(records: Iterable[dict[str, Any]], evaluate: str = "paper",
               paper: dict | None = None) -> list[Row]:
    """Group the ok records into the paper's rows (seeds pooled), sorted as the paper's tables."""
    if evaluate not in EVALUATIONS:
        raise ValueError(f"evaluate must be one of {EVALUATIONS}, got {evaluate!r}")
    paper = paper_results() if paper is None else paper
    rows: dict[tuple, Row] = {}
    for rec in records:
        if rec["status"] != "ok":
            continue
        spec, s = rec["spec"], rec["summary"]
        name = sequence_name(spec["sequence"])
        ev = _evaluated(spec["estimator"], evaluate, s)
        key = (name, spec["scenario"], spec["estimator"], spec["bs"], setup_label(spec, s), ev)
        row = rows.setdefault(key, Row(*key))
        scored = s["smoothed"] if ev == "smoothed" else {k: s[k] for k in ("ate_m", "rmse_xyz_m", "rpe_t_m",
                                                                           "rpe_r_deg")}
        values = {"ate": scored["ate_m"], "ex": scored["rmse_xyz_m"][0], "ey": scored["rmse_xyz_m"][1],
                  "ez": scored["rmse_xyz_m"][2], "rpe_t": scored["rpe_t_m"], "rpe_r": scored["rpe_r_deg"],
                  "bound": s["bound_smooth_m"] if ev == "smoothed" else s["bound_filter_m"],
                  "ate_online": s["ate_m"], "ate_smoothed": s.get("ate_smoothed_m"), "wall_s": rec["wall_s"]}
        for k, v in values.items():
            row.values.setdefault(k, []).append(v)
        row.run_ids.append(rec["run_id"])
        row.seeds.append(spec["seed"])
        approach = PAPER_APPROACH.get(spec["estimator"])
        if deployment_label(spec, s) != "paper" or spec.get("measurement", "toa") != "toa":  # nothing to compare with
            continue
        row.paper = paper.get((row.dataset, PAPER_SCENARIO_NAMES.get(row.scenario, ""), approach or "", row.bs))
    order = {n: i for i, n in enumerate(PAPER_NAMES)}
    scen = {n: i for i, n in enumerate(PAPER_SCENARIO_NAMES)}
    return sorted(rows.values(), key=lambda r: (r.setup, order.get(r.sequence, 99), r.sequence,
                                                scen.get(r.scenario, 9), r.estimator, r.bs))


def ate_avg(rows: list[Row]) -> dict[tuple, tuple[float | None, float | None]]:
    """The paper's ATE_avg: mean ATE over the BS counts of (setup, sequence, scenario, estimator); ours, paper's."""
    groups: dict[tuple, list[Row]] = {}
    for r in rows:
        groups.setdefault((r.setup, r.sequence, r.scenario, r.estimator), []).append(r)
    out = {}
    for key, group in groups.items():
        ours = [r.mean("ate") for r in group]
        theirs = [r.paper["ate"] for r in group if r.paper]
        out[key] = (float(np.mean(ours)) if all(v is not None for v in ours) else None,
                    float(np.mean(theirs)) if len(theirs) == len(group) else None)
    return out


def _num(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _cell(row: Row, metric: str, digits: int = 3) -> str:
    mean, std = row.mean(metric), row.std(metric)
    ours = _num(mean, digits) + (f" ± {std:.{digits}f}" if std is not None else "")
    if row.paper is None:
        return ours
    return f"{ours} / {row.paper[metric]:.{digits}f} ({_num(row.ratio(metric), 2)})"


def markdown_table(rows: list[Row]) -> str:
    """The paper's layout; each metric cell: ours [± std] / paper (ours ÷ paper)."""
    avg = ate_avg(rows)
    seeds = max(len(r.seeds) for r in rows) > 1
    head = ["dataset", "scenario", "approach", "BS", *(HEADERS[m] for m in METRICS), "ATE_avg", "bound (m)",
            "ATE ÷ bound", *(["ATE 95 % CI", "seeds"] if seeds else [])]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    last = None
    for r in rows:
        group = (r.setup, r.sequence, r.scenario, r.estimator)
        ours_avg, paper_avg = avg[group]
        avg_cell = "" if group == last else _num(ours_avg) + (  # once per group, as the paper's merged cell
            f" / {paper_avg:.3f} ({ours_avg / paper_avg:.2f})" if paper_avg and ours_avg is not None else "")
        last = group
        bound = r.mean("bound")
        ratio = None if bound is None or r.mean("ate") is None else r.mean("ate") / bound
        cells = [r.dataset, r.scenario, f"{r.estimator} ({r.evaluated})", str(r.bs),
                 *(_cell(r, m, 4 if m == "rpe_t" else 3) for m in METRICS), avg_cell, _num(bound), _num(ratio, 2)]
        if seeds:
            ci = r.ci95("ate")
            cells += ["–" if ci is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]", str(len(r.seeds))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison(rows: list[Row]) -> dict[str, Any]:
    """How many rows with a paper value we beat, per metric and per approach, and the ATE ratios."""
    compared = [r for r in rows if r.paper is not None and r.mean("ate") is not None]
    out: dict[str, Any] = {"rows": len(compared), "beaten": {}}
    for m in METRICS:
        out["beaten"][m] = sum(r.mean(m) is not None and r.mean(m) < r.paper[m] for r in compared)
    out["by_approach"] = {}
    for est in sorted({r.estimator for r in compared}):
        sub = [r for r in compared if r.estimator == est]
        out["by_approach"][est] = (sum(r.mean("ate") < r.paper["ate"] for r in sub), len(sub))
    if compared:
        ratios = np.array([r.ratio("ate") for r in compared])
        worst, best = compared[int(np.argmax(ratios))], compared[int(np.argmin(ratios))]
        out.update(median_ratio=float(np.median(ratios)), worst=(float(ratios.max()), worst),
                   best=(float(ratios.min()), best))
    return out


def _row_name(r: Row) -> str:
    return f"{r.dataset} {r.scenario} {r.estimator} {r.bs} BS"


def comparison_text(rows: list[Row]) -> str:
    c = comparison(rows)
    if not c["rows"]:
        return "No row has a value in the paper's tables (other sequences, scenarios or estimators)."
    by = ", ".join(f"{est} {k} of {n}" for est, (k, n) in c["by_approach"].items())
    counts = ", ".join(f"{HEADERS[m].split(' ')[0]} {c['beaten'][m]}" for m in METRICS)
    w, b = c["worst"], c["best"]
    return (f"- **ATE lower than the paper's on {c['beaten']['ate']} of {c['rows']} rows** ({by}).\n"
            f"- Rows beaten per metric: {counts} (of {c['rows']}).\n"
            f"- ATE ratio ours ÷ paper: median {c['median_ratio']:.2f}, best {b[0]:.2f} ({_row_name(b[1])}), "
            f"worst {w[0]:.2f} ({_row_name(w[1])}).")


def timing_rows(records: Iterable[dict[str, Any]]) -> dict[tuple[str, str], dict[str, float]]:
    """Our version of the paper's timing table from the runs with the most BS: (method, statistic) → dataset → ms.

    Graph: ms per iSAM2 update (``solve``). ESKF: one IMU predict plus one update per BS of an epoch
    (mean predict + BS × mean update per range; std combined as independent). Pooled over scenarios,
    seeds and setups.
    """
    records = [r for r in records if r["status"] == "ok"]
    top = {}
    for r in records:
        name = sequence_name(r["spec"]["sequence"])
        top[name] = max(top.get(name, 0), r["spec"]["bs"])
    parts: dict[tuple[str, str], list[tuple[int, float, float]]] = {}
    for r in records:
        spec, timing = r["spec"], r["summary"]["timing"]
        name = sequence_name(spec["sequence"])
        if spec["bs"] != top[name]:
            continue
        if spec["estimator"] == "graph" and timing["solve"]["n"]:
            s = timing["solve"]
            parts.setdefault(("graph_ms_per_optimization", name), []).append((s["n"], s["mean_ms"], s["std_ms"]))
        elif spec["estimator"] in ("eskf", "eskf-paper") and timing["update"]["n"]:
            p, u, k = timing["predict"], timing["update"], spec["bs"]
            parts.setdefault(("eskf_ms_per_predict_update", name), []).append(
                (u["n"], p["mean_ms"] + k * u["mean_ms"], float(np.hypot(p["std_ms"], np.sqrt(k) * u["std_ms"]))))
    out: dict[tuple[str, str], dict[str, float]] = {}
    for (method, name), items in parts.items():
        n = np.array([i[0] for i in items], float)
        m = np.array([i[1] for i in items])
        s = np.array([i[2] for i in items])
        mean = float(np.sum(n * m) / n.sum())
        std = float(np.sqrt(np.sum(n * (s**2 + (m - mean) ** 2)) / n.sum()))
        out.setdefault((method, "mean"), {})[PAPER_NAMES.get(name, name)] = mean
        out.setdefault((method, "std"), {})[PAPER_NAMES.get(name, name)] = std
    return out


def timing_markdown(ours: dict, paper: dict) -> str:
    datasets = sorted({d for v in ours.values() for d in v})
    if not datasets:
        return "No graph or ESKF run with timings."
    lines = ["| method | statistic | " + " | ".join(f"{d} ours / paper" for d in datasets) + " |",
             "|---|---|" + "---|" * len(datasets)]
    for key in sorted(ours):
        cells = []
        for d in datasets:
            theirs = paper.get(key, {}).get(d)
            cells.append(_num(ours[key].get(d)) + (f" / {theirs:.2f}" if theirs is not None else ""))
        lines.append(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_csv(rows: list[Row], path: Path) -> None:
    """Every row with all its numbers (means, stds, CI, paper values, ratios, bound, both ATEs)."""
    avg = ate_avg(rows)
    fields = ["dataset", "sequence", "scenario", "approach", "bs", "setup", "evaluated", "seeds"]
    for m in METRICS:
        fields += [f"{m}_mean", f"{m}_std", f"paper_{m}", f"ratio_{m}"]
    fields += ["ate_ci95_low", "ate_ci95_high", "ate_avg", "paper_ate_avg", "bound_m", "ate_online_mean",
               "ate_smoothed_mean", "wall_s_mean", "run_ids"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            ci = r.ci95("ate") or (None, None)
            ours_avg, paper_avg = avg[(r.setup, r.sequence, r.scenario, r.estimator)]
            out = {"dataset": r.dataset, "sequence": r.sequence, "scenario": r.scenario, "approach": r.estimator,
                   "bs": r.bs, "setup": r.setup, "evaluated": r.evaluated, "seeds": " ".join(map(str, r.seeds)),
                   "ate_ci95_low": ci[0], "ate_ci95_high": ci[1], "ate_avg": ours_avg, "paper_ate_avg": paper_avg,
                   "bound_m": r.mean("bound"), "ate_online_mean": r.mean("ate_online"),
                   "ate_smoothed_mean": r.mean("ate_smoothed"), "wall_s_mean": r.mean("wall_s"),
                   "run_ids": " ".join(r.run_ids)}
            for m in METRICS:
                out.update({f"{m}_mean": r.mean(m), f"{m}_std": r.std(m),
                            f"paper_{m}": None if r.paper is None else r.paper[m], f"ratio_{m}": r.ratio(m)})
            w.writerow(out)


def write_timing_csv(ours: dict, paper: dict, path: Path) -> None:
    datasets = sorted({d for v in ours.values() for d in v})
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "statistic", "source", *datasets])
        for key in sorted(ours):
            w.writerow([*key, "toa5g", *(ours[key].get(d, "") for d in datasets)])
            if any(d in paper.get(key, {}) for d in datasets):
                w.writerow([*key, "paper", *(paper[key].get(d, "") for d in datasets)])


@dataclass
class Report:
    """What :func:`write_report` wrote, and the rows it wrote it from."""

    folder: Path
    rows: list[Row]
    files: list[Path]
    failed: list[dict[str, Any]]


def write_report(folder: str | os.PathLike, evaluate: str = "paper", paper_csv: str | None = None,
                 timing_csv: str | None = None, figures: bool = True) -> Report:
    """Write ``report.md``, ``table.csv``, ``timing.csv`` and the figures into a sweep folder.

    Raises:
        FileNotFoundError: the folder holds no ``records.jsonl``.
    """
    from toa5g._machine import machine_line

    folder = Path(folder)
    if not (folder / RECORDS).is_file():
        raise FileNotFoundError(f"{folder}: no {RECORDS}; point at the --out folder of a toa5g sweep")
    records = list(latest_records(read_records(folder / RECORDS)).values())
    ok = [r for r in records if r["status"] == "ok"]
    failed = [r for r in records if r["status"] != "ok"]
    rows = build_rows(ok, evaluate, paper_results(paper_csv))
    ours_t, paper_t = timing_rows(ok), paper_timing(timing_csv)
    written = [folder / "report.md", folder / "table.csv", folder / "timing.csv"]
    cpu_s = sum(r["wall_s"] for r in records)
    versions = sorted({r["version"] for r in records})
    md = [f"# toa5g sweep report: {folder.name}", "",
          f"{len(records)} runs: {len(ok)} ok, {len(failed)} failed; {cpu_s:.0f} s of run time in all "
          f"(toa5g {', '.join(versions)}; report machine: {machine_line()}).", "",
          "Each cell: ours (mean ± sample std over seeds) / the paper's value (ours ÷ paper). Estimators are "
          f"scored as {'the paper scores them (ESKF online, graph smoothed)' if evaluate == 'paper' else evaluate}; "
          "the bound is the posterior Cramér–Rao bound of that estimate (filtering or smoothing), ATE_avg the "
          "mean ATE over the BS counts.", ""]
    for setup in sorted({r.setup for r in rows}):
        sub = [r for r in rows if r.setup == setup]
        md += [f"## {setup}", "", markdown_table(sub), "", comparison_text(sub), ""]
    md += ["## Timing (runs with the most BS, ms)", "", timing_markdown(ours_t, paper_t), "",
           "Graph: per iSAM2 update. ESKF: mean predict + BS × mean update per range (the paper's predict + "
           "update cycle). Timings come from runs that shared the machine with the sweep's other workers.", ""]
    if failed:
        md += ["## Failed runs", "", "| run | error |", "|---|---|"]
        md += [f"| {r['run_id']} {RunSpec.from_dict(r['spec']).label} | {r['error']['type']}: "
               f"{r['error']['message'][:200].replace('|', '/')} |" for r in failed]
        md.append("")
    if figures and rows:
        from toa5g._figures import write_figures

        pngs = write_figures(folder, rows)
        written += pngs
        md += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in pngs] + [""]
    (folder / "report.md").write_text("\n".join(md))
    write_csv(rows, folder / "table.csv")
    write_timing_csv(ours_t, paper_t, folder / "timing.csv")
    return Report(folder, rows, written, failed)


__all__ = ["Report", "Row", "build_rows", "comparison", "load_arrays", "paper_results", "paper_timing",
           "write_report"]
