"""Range-error statistics of the signal-level ToA chain next to the paper's (paper_toa_error_stats.csv).

For each sequence, scenario and detector: the per-BS error std (and mean), the RMS over all BS, the
outliers (|error| > one sample c/fs) and the RMS without them. Channels: the stored QuaDRiGa files
along the EuRoC flights, or our generator (``--channel model``, one row per seed) on the same tracks.

    python examples/toa_error_table.py [--channel quadriga|model] [--seeds 0 1 2] [--out results/toa_errors.jsonl]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import numpy as np

from toa5g import progress_bar, results_dir
from toa5g.radio import ChannelModel, SignalRadio, Snr, get_scenario, load_quadriga, simulate_toa
from toa5g.report import PAPER_SCENARIO_NAMES
from toa5g.sweep import PAPER_NAMES


def _paper_stats(path: Path | None) -> dict[tuple[str, str, str], list[float]]:
    if path is None or not path.is_file():
        return {}
    with open(path) as f:
        return {(r["dataset"], r["scenario"], r["statistic"]): [float(r[f"bs{k}_m"]) for k in range(1, 6)]
                for r in csv.DictReader(f)}


def error_row(err: np.ndarray, step_m: float) -> dict:
    """Statistics of a (K, N) range-error array; outliers are errors beyond one sample ``step_m``."""
    out = np.abs(err) > step_m
    core = err[~out]
    return {"mean_m": err.mean(axis=1).tolist(), "std_m": err.std(axis=1).tolist(),
            "rms_m": float(np.sqrt(np.mean(err ** 2))), "outliers": int(out.sum()), "n": int(err.size),
            "core_rms_m": float(np.sqrt(np.mean(core ** 2))) if core.size else float("nan")}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quadriga", type=Path, default=os.environ.get("TOA5G_QUADRIGA_DIR"),
                        help="stored channels, <SEQUENCE>/<SCENARIO>.npz [default: $TOA5G_QUADRIGA_DIR]")
    reference = os.environ.get("TOA5G_REFERENCE_DIR")
    parser.add_argument("--paper", type=Path, default=reference and Path(reference) / "paper_toa_error_stats.csv",
                        help="the paper's ToA error statistics (CSV) to print beside ours [default: "
                             "$TOA5G_REFERENCE_DIR/paper_toa_error_stats.csv; none: not printed]")
    parser.add_argument("--sequences", nargs="+", default=["V1_01_easy", "V1_03_difficult", "V2_02_medium"])
    parser.add_argument("--scenarios", nargs="+", default=list(PAPER_SCENARIO_NAMES))
    parser.add_argument("--detectors", nargs="+", default=["paper", "refined", "tapered", "robust"])
    parser.add_argument("--channel", choices=("quadriga", "model"), default="quadriga")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--snr-db", type=float, default=10.0)
    parser.add_argument("--out", type=Path, default=results_dir() / "toa_errors.jsonl",
                        help="JSONL rows, appended as they finish [default: %(default)s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    if args.quadriga is None:
        parser.error("pass --quadriga DIR (stored channels, <SEQUENCE>/<SCENARIO>.npz) or set TOA5G_QUADRIGA_DIR")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    paper = _paper_stats(args.paper)
    rows = []
    total = (len(args.sequences) * len(args.scenarios) * (len(args.seeds) if args.channel == "model" else 1) *
             len(args.detectors))
    with open(args.out, "a") as sink, progress_bar(total, "ToA tables", "table", not args.no_progress) as bar:
        for name in args.sequences:
            for scenario in args.scenarios:
                stored = load_quadriga(args.quadriga / name / f"{get_scenario(scenario).channel_model}.npz")
                for seed in args.seeds if args.channel == "model" else [None]:
                    rng = np.random.default_rng(seed if seed is not None else 0)
                    channels = stored if seed is None else ChannelModel(scenario=scenario).generate(
                        stored.t, stored.p_rx_W, stored.p_bs_W, rng)
                    for detector in args.detectors:
                        radio = SignalRadio(scenario=scenario, detector=detector, snr=Snr(snr_db=args.snr_db))
                        err = simulate_toa(channels, radio, rng).error_m
                        row = {"sequence": name, "scenario": scenario, "detector": detector, "channel": args.channel,
                               "seed": seed, "snr_db": args.snr_db,
                               **error_row(err, get_scenario(scenario).sample_spacing_m)}
                        sink.write(json.dumps(row) + "\n")
                        sink.flush()
                        bar.update()
                        rows.append(row)

    print(f"# range error [m], {args.channel} channels, SNR {args.snr_db:g} dB/RE, 5 BS; outliers: |error| > c/fs")
    print("| sequence | scenario | detector | seed | std BS1..BS5 | paper std BS1..BS5 | mean BS1..BS5 | RMS | "
          "outliers | RMS w/o outliers |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ref = paper.get((PAPER_NAMES.get(r["sequence"], ""), PAPER_SCENARIO_NAMES[r["scenario"]], "std"))
        ref_s = " ".join(f"{v:.2f}" for v in ref) if ref and r["detector"] == "paper" else ""
        print(f"| {r['sequence']} | {r['scenario']} | {r['detector']} | {r['seed'] if r['seed'] is not None else ''} | "
              f"{' '.join(f'{v:.3f}' for v in r['std_m'])} | {ref_s} | {' '.join(f'{v:+.3f}' for v in r['mean_m'])} | "
              f"{r['rms_m']:.3f} | {r['outliers']}/{r['n']} | {r['core_rms_m']:.3f} |")
    return rows


if __name__ == "__main__":
    main()
