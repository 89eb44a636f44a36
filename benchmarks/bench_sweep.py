"""What the sweep machinery costs and what parallel workers buy: the same runs called directly, through
``run_sweep`` with the serial backend (store, records, arrays), and with 1..N worker processes.

The reference is a plain loop of ``run_replay`` over the same specs in this process, measured in the same
run. Wall seconds, median of repeats; a fresh results folder every time (nothing is skipped).

    python benchmarks/bench_sweep.py [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
from _common import machine_line

from toa5g._backends import default_workers
from toa5g.env import run_replay
from toa5g.sweep import SweepGrid, run_sweep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few short runs (CI smoke)")
    args = parser.parse_args()
    seconds, seeds, repeats = (5.0, (0, 1), 1) if args.quick else (30.0, (0, 1, 2, 3), 3)
    grid = SweepGrid(sequences=("builtin:lissajous",), imu=("sim",), scenarios=("mmmagic",), bs=(4, 5),
                     estimators=("eskf", "graph"), seeds=seeds, duration_s=seconds)
    specs = grid.runs()
    print(f"# {len(specs)} replays of {seconds:g} s (builtin:lissajous, sim IMU, eskf + graph), wall s, "
          f"median of {repeats}")
    print(f"# {machine_line()}")

    def direct() -> None:
        for s in specs:
            run_replay(s.replay_config(), estimator_options=s.options)

    def swept(backend: str, workers: int | None) -> None:
        with tempfile.TemporaryDirectory() as out:
            outcome = run_sweep(specs, out, backend=backend, workers=workers, progress=False)
            assert outcome.ran == len(specs) and outcome.failed == 0

    rows = [("run_replay loop (reference)", direct), ("run_sweep, serial", lambda: swept("serial", None))]
    rows += [(f"run_sweep, process, {n} workers", lambda n=n: swept("process", n))
             for n in sorted({1, default_workers()})]
    print(f"{'how':36s} {'wall s':>8s} {'per run s':>10s} {'vs reference':>13s}")
    reference = None
    for label, fn in rows:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        wall = float(np.median(times))
        reference = reference or wall
        print(f"{label:36s} {wall:8.2f} {wall / len(specs):10.3f} {wall / reference:12.2f}x")
    print("# the process rows include starting the workers (spawn + imports), once per sweep")


if __name__ == "__main__":
    main()
