"""What an export adds to a replay: wall time of the run alone, with ``--export-dir`` and with a ROS 2 bag, and sizes.

The same replay in this process each time (the export is written after the run is scored); a first, untimed
run warms imports and caches, then each repeat times the plain run and the exports one after the other, and the
added cost is the median of the paired differences (drift of a noisy machine cancels). Default: the paper's
V1_01_easy setting (real IMU, mmMAGIC, 5 BS, quantized, ESKF) when the EuRoC folder is there, else a built-in
flight of the same length.

    python benchmarks/bench_export.py [--euroc DIR] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from _common import DEFAULT_EUROC, machine_line, median_time

from toa5g.env import ReplayConfig, run_replay


def _size_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--euroc", type=Path, default=DEFAULT_EUROC)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="a 20 s built-in run, one repeat (CI smoke)")
    args = parser.parse_args()
    folder = args.euroc / "V1_01_easy"
    if args.quick or not folder.is_dir():
        config = ReplayConfig(sequence="builtin:lissajous", duration_s=20.0 if args.quick else 145.0)
    else:
        config = ReplayConfig(sequence=str(folder), imu="real",
                              ground_truth=str(folder / "groundtruth_tum" / "V1_01_easy_original.txt"))
    repeats = 1 if args.quick else args.repeats
    kinds = {"--export-dir": None, "--export-dir --bag mcap": "mcap", "--export-dir --bag sqlite3": "sqlite3"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "export"
        run_replay(config)  # warm-up: imports, caches
        rows: dict[str, list[float]] = {"replay": [], **{k: [] for k in kinds}}
        sizes: dict[str, float] = {}
        for _ in range(repeats):
            rows["replay"].append(median_time(lambda: run_replay(config), 1))
            for label, bag in kinds.items():
                shutil.rmtree(out, ignore_errors=True)
                rows[label].append(median_time(lambda b=bag: run_replay(config, export=out, bag=b), 1))
                sizes[label] = _size_mb(out)
    plain = float(np.median(rows["replay"]))
    print(f"# Export cost: {config.sequence.split('/')[-1]} replay, {config.estimator}, median of {repeats}")
    print(f"# {machine_line()}")
    print("| run | wall [s] | folder [MB] | added (median of paired differences) |")
    print("|---|---|---|---|")
    print(f"| replay | {plain:.2f} | – | – |")
    for label in kinds:
        added = float(np.median(np.array(rows[label]) - np.array(rows["replay"])))
        print(f"| replay {label} | {float(np.median(rows[label])):.2f} | {sizes[label]:.1f} | "
              f"{added:+.2f} s ({100 * added / plain:+.0f} %) |")


if __name__ == "__main__":
    main()
