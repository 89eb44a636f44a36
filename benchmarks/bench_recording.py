"""What a Rerun recording adds to a replay: wall time with and without ``--rrd``, and the file size.

Both runs are the same replay in this process (the recording is written after the run is scored). A
first, untimed run warms imports and caches; the timed runs alternate (plain, recorded) per repeat.
Default: the paper's V1_01_easy setting (real IMU, mmMAGIC, 5 BS, quantized, ESKF) when the EuRoC
folder is there, else a built-in flight of the same length.

    python benchmarks/bench_recording.py [--euroc DIR] [--estimator eskf] [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from _common import DEFAULT_EUROC, machine_line, median_time

from toa5g.env import ReplayConfig, run_replay


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--euroc", type=Path, default=DEFAULT_EUROC)
    parser.add_argument("--estimator", default="eskf")
    parser.add_argument("--quick", action="store_true", help="a 20 s built-in run, one repeat (CI smoke)")
    args = parser.parse_args()
    folder = args.euroc / "V1_01_easy"
    if args.quick or not folder.is_dir():
        config = ReplayConfig(sequence="builtin:lissajous", duration_s=20.0 if args.quick else 145.0,
                              estimator=args.estimator)
    else:
        config = ReplayConfig(sequence=str(folder), imu="real", estimator=args.estimator,
                              ground_truth=str(folder / "groundtruth_tum" / "V1_01_easy_original.txt"))
    repeats = 1 if args.quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        run_replay(config, record_path=path)  # warm-up: imports, caches
        pairs = [(median_time(lambda: run_replay(config), 1),
                  median_time(lambda: run_replay(config, record_path=path), 1)) for _ in range(repeats)]
        plain, recorded = (float(np.median(x)) for x in zip(*pairs, strict=True))
        added = float(np.median([r - p for p, r in pairs]))  # paired: drift of a noisy machine cancels
        size = path.stat().st_size
    print(f"# Rerun recording cost: {config.sequence.split('/')[-1]} replay, {config.estimator}, median of {repeats}")
    print(f"# {machine_line()}")
    print("| run | wall [s] | file [MB] | added (median of paired differences) |")
    print("|---|---|---|---|")
    print(f"| replay | {plain:.2f} | – | – |")
    print(f"| replay + --rrd | {recorded:.2f} | {size / 1e6:.1f} | {added:+.2f} s ({100 * added / plain:+.1f} %) |")


if __name__ == "__main__":
    main()
