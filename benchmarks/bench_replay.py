"""Replay speed: wall time per simulated second, ESKF predict/update medians, vs a bare MuJoCo loop.

    python benchmarks/bench_replay.py [--sequence PATH --ground-truth FILE] [--repeats 3] [--quick]

The reference is a bare ``mj_step`` loop at 1 kHz over the same simulated time, measured in the same
run, so the ratio holds on a noisy machine. The paper reports 0.39 ± 0.20 ms per ESKF predict+update
cycle (Python).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_EUROC, machine_line, median_time

from toa5g.env import QuadrotorPhysics, ReplayConfig, run_replay


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    v101 = DEFAULT_EUROC / "V1_01_easy"
    parser.add_argument("--sequence", default=str(v101) if v101.is_dir() else "builtin:lissajous")
    parser.add_argument("--ground-truth", default=str(v101 / "groundtruth_tum/V1_01_easy_original.txt")
                        if v101.is_dir() else None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="20 s of the sequence, 1 repeat (CI smoke)")
    args = parser.parse_args(argv)
    duration = 20.0 if args.quick else None
    repeats = 1 if args.quick else args.repeats

    print(machine_line())
    rows = []
    for imu in ("real", "sim") if not args.sequence.startswith("builtin:") else ("sim",):
        results = [run_replay(ReplayConfig(sequence=args.sequence, ground_truth=args.ground_truth, imu=imu,
                                           duration_s=duration)).summary for _ in range(repeats)]
        sim_s = results[0]["duration_s"]
        wall = float(np.median([r["wall_s"] for r in results]))
        predict = float(np.median([r["timing"]["predict"]["median_ms"] for r in results])) * 1e3
        update = float(np.median([r["timing"]["update"]["median_ms"] for r in results])) * 1e3
        rows.append((imu, results[0]["sequence"], sim_s, wall, predict, update, results[0]["bs"]))

    physics = QuadrotorPhysics()
    physics.reset()

    def bare_loop() -> None:
        for _ in range(int(rows[0][2] * 1000)):
            mujoco.mj_step(physics.model, physics.data)

    bare = median_time(bare_loop, repeats)
    print(f"bare MuJoCo mj_step loop at 1 kHz: {bare / rows[0][2] * 1e3:.2f} ms per simulated second")
    print()
    print(f"| sequence | imu | simulated [s] | wall [s] | wall per sim-s [ms] | × bare MuJoCo | ESKF predict "
          f"median [µs] | ESKF update median [µs/range] | predict + {rows[0][6]} updates [µs] | paper cycle [µs] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for imu, seq, sim_s, wall, predict, update, n_bs in rows:
        print(f"| {seq} | {imu} | {sim_s:.1f} | {wall:.2f} | {wall / sim_s * 1e3:.2f} | "
              f"{wall / (bare / rows[0][2] * sim_s):.1f} | {predict:.1f} | {update:.1f} | "
              f"{predict + n_bs * update:.1f} | 390 ± 200 |")


if __name__ == "__main__":
    main()
