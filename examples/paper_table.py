"""The paper's results table on EuRoC: every scenario × 2..5 BS, our estimators next to the paper's rows.

    python examples/paper_table.py --euroc DIR [--imu real sim] [--estimators eskf graph] [--out DIR]
    python examples/paper_table.py --imu real --scenarios mmmagic --bs 5 --seeds 0 1 2 3 4 --option zupt=false
    python examples/paper_table.py --radio signal --detectors paper refined --channel quadriga \
        --scenarios mmmagic --bs 5 --out results/signal

Columns: online ATE (the estimate as it ran), smoothed ATE (RTS pass / graph smoothing), and the
posterior Cramér–Rao bounds (filtering, smoothing) of the run, beside the paper's ESKF and graph ATE.

A thin layer over ``toa5g.sweep``: the arguments become a ``SweepGrid``, ``run_sweep`` runs it into the ``--out``
folder (each finished run appended to its records.jsonl at once, a rerun skips what is done, a failing run is
recorded), and this prints the table of every run with more columns than the sweep's report. The same grid as a
command: ``toa5g sweep --sequences ... --out DIR``, which also writes the paper-layout report and figures.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from toa5g import results_dir
from toa5g.cli import parse_options
from toa5g.report import PAPER_SCENARIO_NAMES, paper_results
from toa5g.sweep import PAPER_NAMES, SweepGrid, run_sweep


def _channel_label(channel: str | None) -> str:
    return "model" if channel in (None, "model") else "quadriga"


def _f(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--euroc", type=Path, default=os.environ.get("TOA5G_EUROC_DIR"),
                        help="the folder holding the EuRoC sequences [default: $TOA5G_EUROC_DIR]")
    parser.add_argument("--paper", type=Path, default=None, help="the paper's results CSV [default: packaged copy]")
    parser.add_argument("--sequences", nargs="+", default=["V1_01_easy", "V1_03_difficult", "V2_02_medium"])
    parser.add_argument("--imu", nargs="+", default=["real", "sim"], choices=("real", "sim"))
    parser.add_argument("--scenarios", nargs="+", default=list(PAPER_SCENARIO_NAMES))
    parser.add_argument("--bs", nargs="+", type=int, default=[2, 3, 4, 5])
    parser.add_argument("--radio", default="quantized", choices=("gaussian", "quantized", "signal"))
    parser.add_argument("--detectors", nargs="+", default=["paper"], help="ToA detectors of --radio signal")
    parser.add_argument("--channel", default="quadriga", choices=("quadriga", "model"),
                        help="--radio signal channels: the stored QuaDRiGa files or our generator")
    parser.add_argument("--quadriga", type=Path, default=os.environ.get("TOA5G_QUADRIGA_DIR"),
                        help="stored channels, <SEQUENCE>/<SCENARIO>.npz [default: $TOA5G_QUADRIGA_DIR]")
    parser.add_argument("--estimators", nargs="+", default=["eskf"], help="registered estimator names")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="estimator option for every run (as toa5g replay --option)")
    parser.add_argument("--seeds", "--seed", nargs="+", type=int, default=[0],
                        help="seeds to run; with several, a mean ± std table over them follows")
    parser.add_argument("--out", type=Path, default=results_dir() / "paper_table",
                        help="the sweep folder (records.jsonl, runs/) [default: %(default)s]")
    parser.add_argument("--workers", type=int, default=1, help="parallel runs (processes) [default: 1]")
    parser.add_argument("--rrd-dir", type=Path, default=None,
                        help="also write each run as a Rerun recording there (<run_id>.rrd)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    if args.euroc is None:
        parser.error("pass --euroc DIR (the folder holding V1_01_easy, ...) or set TOA5G_EUROC_DIR")
    if args.radio == "signal" and args.channel == "quadriga" and args.quadriga is None:
        parser.error("--channel quadriga needs --quadriga DIR (or TOA5G_QUADRIGA_DIR); --channel model needs none")

    label = " ".join(sorted(args.option))
    grid = SweepGrid(sequences=tuple(args.sequences), euroc=str(args.euroc), imu=tuple(args.imu),
                     scenarios=tuple(args.scenarios), bs=tuple(args.bs), radios=(args.radio,),
                     detectors=tuple(args.detectors) if args.radio == "signal" else None,
                     channel=args.channel if args.radio == "signal" else "model",
                     quadriga=None if args.quadriga is None else str(args.quadriga),
                     estimators=tuple(args.estimators), seeds=tuple(args.seeds),
                     options={"*": parse_options(args.option)} if args.option else {})
    outcome = run_sweep(grid, args.out, backend="serial" if args.workers == 1 else "process",
                        workers=None if args.workers == 1 else args.workers, progress=not args.no_progress,
                        rrd_dir=args.rrd_dir)
    failed = [r for r in outcome.records if r["status"] != "ok"]
    for r in failed:
        print(f"FAILED {r['run_id']}: {r['error']['type']}: {r['error']['message']}")
    rows = [{**r["summary"], "options": label} for r in outcome.records if r["status"] == "ok"]

    paper = paper_results(args.paper)
    print("| imu | sequence | scenario | BS | radio | estimator | range RMS | ATE online | ATE smoothed | "
          "bound filter | bound smooth | paper ESKF | paper graph | E_z | RPE_T | NEES | gated |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        key = (PAPER_NAMES.get(r["sequence"], r["sequence"]), PAPER_SCENARIO_NAMES[r["scenario"]])
        p_eskf, p_graph = (paper.get((*key, a, r["bs"]), {}).get("ate") for a in ("eskf", "graph"))
        radio = r["radio"] + (f"/{r['detector']}/{_channel_label(r['channel'])}" if r["radio"] == "signal" else "")
        est = r["estimator"] + (f" ({r['options']})" if r.get("options") else "")
        print(f"| {r['imu']} | {r['sequence']} | {r['scenario']} | {r['bs']} | {radio} | {est} | "
              f"{r['range_error']['rms_m']:.3f} | {r['ate_m']:.3f} | {_f(r.get('ate_smoothed_m'))} | "
              f"{_f(r.get('bound_filter_m'))} | {_f(r.get('bound_smooth_m'))} | "
              f"{_f(p_eskf)} | {_f(p_graph)} | "
              f"{r['rmse_xyz_m'][2]:.3f} | {r['rpe_t_m']:.4f} | {_f(r.get('nees_mean'), 1)} | "
              f"{r.get('gated_ranges', '–')} |")
    if len(args.seeds) > 1:
        _seed_summary(rows)
    return rows


def _seed_summary(rows: list[dict]) -> None:
    """Mean ± standard deviation of the ATEs over the seeds of each configuration."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["imu"], r["sequence"], r["scenario"], r["bs"], r["radio"], r.get("detector"),
                           r["estimator"], r.get("options", "")), []).append(r)
    print("\n| imu | sequence | scenario | BS | radio | estimator | seeds | ATE online | ATE smoothed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (imu, seq, scenario, bs, radio, detector, est, opts), group in groups.items():
        cells = []
        for field in ("ate_m", "ate_smoothed_m"):
            values = np.array([g[field] for g in group if g.get(field) is not None], float)
            cells.append(f"{values.mean():.3f} ± {values.std():.3f}" if values.size else "–")
        print(f"| {imu} | {seq} | {scenario} | {bs} | {radio}{'/' + detector if detector else ''} | "
              f"{est}{f' ({opts})' if opts else ''} | {len(group)} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
