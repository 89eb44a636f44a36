"""The paper's ESKF table on EuRoC: every scenario × 2..5 BS, our ESKF next to the paper's rows.

    python examples/paper_eskf_table.py --euroc DIR [--imu real sim] [--out results/eskf_table.jsonl]
    python examples/paper_eskf_table.py --radio signal --detectors paper refined --channel quadriga \
        --scenarios mmmagic --bs 5 --out results/eskf_signal.jsonl

Each finished run is appended to the JSONL file at once (a crash loses nothing done; a rerun skips
the rows already there). V1_01_easy ships without an ASL ground-truth file in some copies: the TUM
file ``groundtruth_tum/V1_01_easy_original.txt`` next to it is used when present.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

from toa5g.env import ReplayConfig, run_replay
from toa5g.radio import get_scenario

PAPER_NAMES = {"V1_01_easy": "V101", "V1_03_difficult": "V103", "V2_02_medium": "V202"}
PAPER_SCENARIOS = {"industrial": "QuaDRiGa-Industrial-LOS", "3gpp": "3GPP-38.901-Indoor-LOS",
                   "mmmagic": "mmMAGIC-Indoor-LOS"}
REPO = Path(__file__).resolve().parents[1]


def _ground_truth(folder: Path) -> str | None:
    asl = folder / "mav0" / "state_groundtruth_estimate0"
    if (asl / "data.csv").is_file() or (asl / "data.csv.gz").is_file():
        return None
    tum = folder / "groundtruth_tum" / f"{folder.name}_original.txt"
    return str(tum) if tum.is_file() else None


def _channel_label(channel: str | None) -> str:
    return "model" if channel in (None, "model") else "quadriga"


def _paper_rows(path: Path) -> dict[tuple[str, str, int], dict]:
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["approach"] == "eskf"]
    return {(r["dataset"], r["scenario"], int(r["bs_num"])): r for r in rows}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    default_euroc = Path(os.environ.get("TOA5G_EUROC_DIR", REPO.parent / "shared" / "euroc"))
    parser.add_argument("--euroc", type=Path, default=default_euroc)
    parser.add_argument("--paper", type=Path, default=REPO.parent / "shared" / "reference" / "paper_results.csv")
    parser.add_argument("--sequences", nargs="+", default=list(PAPER_NAMES))
    parser.add_argument("--imu", nargs="+", default=["real", "sim"], choices=("real", "sim"))
    parser.add_argument("--scenarios", nargs="+", default=list(PAPER_SCENARIOS))
    parser.add_argument("--bs", nargs="+", type=int, default=[2, 3, 4, 5])
    parser.add_argument("--radio", default="quantized", choices=("gaussian", "quantized", "signal"))
    parser.add_argument("--detectors", nargs="+", default=["paper"], help="ToA detectors of --radio signal")
    parser.add_argument("--channel", default="quadriga", choices=("quadriga", "model"),
                        help="--radio signal channels: the stored QuaDRiGa files or our generator")
    parser.add_argument("--quadriga", type=Path,
                        default=Path(os.environ.get("TOA5G_QUADRIGA_DIR", REPO.parent / "shared" / "quadriga")))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "eskf_table.jsonl")
    args = parser.parse_args(argv)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if args.out.is_file():
        for line in args.out.read_text().splitlines():
            row = json.loads(line)
            done[(row["sequence"], row["imu"], row["scenario"], row["bs"], row["radio"], row.get("detector"),
                  row.get("channel"), row["seed"])] = row
    detectors = args.detectors if args.radio == "signal" else [None]
    rows = []
    with open(args.out, "a") as sink:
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
                            key = (name, imu, scenario, bs, args.radio, detector, channel, args.seed)
                            if key not in done:
                                config = ReplayConfig(sequence=str(folder), ground_truth=_ground_truth(folder),
                                                      imu=imu, scenario=scenario, bs=bs, radio=args.radio,
                                                      detector=detector or "paper", channel=channel or "model",
                                                      seed=args.seed)
                                done[key] = run_replay(config).summary
                                sink.write(json.dumps(done[key]) + "\n")
                                sink.flush()
                            rows.append(done[key])

    paper = _paper_rows(args.paper) if args.paper.is_file() else {}
    print("| imu | sequence | scenario | BS | radio | range RMS [m] | ATE [m] | paper ATE [m] | E_x | E_y | E_z | "
          "paper E_z | RPE_T [m] | RPE_R [deg] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        p = paper.get((PAPER_NAMES.get(r["sequence"], r["sequence"]), PAPER_SCENARIOS[r["scenario"]], r["bs"]), {})
        ex, ey, ez = r["rmse_xyz_m"]
        radio = r["radio"] + (f"/{r['detector']}/{_channel_label(r['channel'])}" if r["radio"] == "signal" else "")
        print(f"| {r['imu']} | {r['sequence']} | {r['scenario']} | {r['bs']} | {radio} | "
              f"{r['range_error']['rms_m']:.3f} | {r['ate_m']:.3f} | "
              f"{float(p.get('ate_m', 'nan')):.3f} | {ex:.3f} | {ey:.3f} | {ez:.3f} | "
              f"{float(p.get('ez_m', 'nan')):.3f} | {r['rpe_t_m']:.4f} | {r['rpe_r_deg']:.3f} |")
    return rows


if __name__ == "__main__":
    main()
