"""The paper's results table on EuRoC: every scenario × 2..5 BS, our estimators next to the paper's rows.

    python examples/paper_table.py --euroc DIR [--imu real sim] [--estimators eskf graph] [--out results/table.jsonl]
    python examples/paper_table.py --imu real --scenarios mmmagic --bs 5 --seeds 0 1 2 3 4 --option zupt=false
    python examples/paper_table.py --radio signal --detectors paper refined --channel quadriga \
        --scenarios mmmagic --bs 5 --out results/signal.jsonl

Columns: online ATE (the estimate as it ran), smoothed ATE (RTS pass / graph smoothing), and the
posterior Cramér–Rao bounds (filtering, smoothing) of the run, beside the paper's ESKF and graph ATE.

Each finished run is appended to the JSONL file at once (a crash loses nothing done; a rerun skips
the rows already there). V1_01_easy ships without an ASL ground-truth file in some copies: the TUM
file ``groundtruth_tum/V1_01_easy_original.txt`` next to it is used when present.

This prints one table as it goes, in one process. For whole grids (parallel workers or Ray, resumption,
failures recorded, the paper-layout report with ratios and figures) use ``toa5g sweep``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
from pathlib import Path

import numpy as np

from toa5g import progress_bar, results_dir
from toa5g.cli import parse_options
from toa5g.env import ReplayConfig, run_replay
from toa5g.radio import get_scenario
from toa5g.report import PAPER_SCENARIO_NAMES, paper_results
from toa5g.sweep import PAPER_NAMES, ground_truth_override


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
    parser.add_argument("--out", type=Path, default=results_dir() / "table.jsonl",
                        help="JSONL rows, appended as they finish [default: %(default)s]")
    parser.add_argument("--rrd-dir", type=Path, default=None,
                        help="also write each run as a Rerun recording there (one .rrd per run)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    if args.euroc is None:
        parser.error("pass --euroc DIR (the folder holding V1_01_easy, ...) or set TOA5G_EUROC_DIR")
    if args.radio == "signal" and args.channel == "quadriga" and args.quadriga is None:
        parser.error("--channel quadriga needs --quadriga DIR (or TOA5G_QUADRIGA_DIR); --channel model needs none")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if args.out.is_file():
        for line in args.out.read_text().splitlines():
            row = json.loads(line)
            done[(row["sequence"], row["imu"], row["scenario"], row["bs"], row["radio"], row.get("detector"),
                  row.get("channel"), row["estimator"], row.get("options", ""), row["seed"])] = row
    detectors = args.detectors if args.radio == "signal" else [None]
    options = parse_options(args.option)
    label = " ".join(sorted(args.option))
    rows = []
    total = (len(args.imu) * len(args.sequences) * len(args.scenarios) * len(args.bs) * len(detectors) *
             len(args.estimators) * len(args.seeds))
    with open(args.out, "a") as sink, progress_bar(total, "replays", "run", not args.no_progress) as bar:
        for imu in args.imu:
            for name in args.sequences:
                folder = args.euroc / name
                for scenario in args.scenarios:
                    channel = None
                    if args.radio == "signal":
                        channel = "model" if args.channel == "model" else str(
                            args.quadriga / name / f"{get_scenario(scenario).channel_model}.npz")
                    for bs in args.bs:
                        for detector in detectors:
                            for estimator, seed in itertools.product(args.estimators, args.seeds):
                                key = (name, imu, scenario, bs, args.radio, detector, channel, estimator, label,
                                       seed)
                                if key not in done:
                                    config = ReplayConfig(
                                        sequence=str(folder), ground_truth=ground_truth_override(folder), imu=imu,
                                        scenario=scenario, bs=bs, radio=args.radio, detector=detector or "paper",
                                        channel=channel or "model", estimator=estimator, seed=seed)
                                    parts = [name, imu, scenario, f"{bs}bs", args.radio, detector,
                                             channel and args.channel, estimator, label, f"seed{seed}"]
                                    rrd = None if args.rrd_dir is None else args.rrd_dir / (
                                        "_".join(str(k) for k in parts if k).replace(" ", "_") + ".rrd")
                                    done[key] = {**run_replay(config, estimator_options=options,
                                                              record_path=rrd).summary, "options": label}
                                    sink.write(json.dumps(done[key]) + "\n")
                                    sink.flush()
                                rows.append(done[key])
                                bar.update()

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
