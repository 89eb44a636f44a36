"""Replay one trajectory through every registered estimator and compare them.

    python examples/compare_estimators.py                      # built-in Lissajous, 60 s
    python examples/compare_estimators.py --sequence PATH/V1_01_easy --ground-truth GT.txt --imu real
"""

from __future__ import annotations

import argparse

from toa5g.env import ReplayConfig, run_replay
from toa5g.estimators import estimator_names


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequence", default="builtin:lissajous")
    parser.add_argument("--ground-truth", default=None)
    parser.add_argument("--imu", default="sim", choices=("sim", "real"))
    parser.add_argument("--duration-s", type=float, default=None)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rows = []
    print(f"{'estimator':<10} {'ATE [m]':>9} {'ATE SE(3) [m]':>14} {'RPE [m]':>9} {'wall [s]':>9}")
    for name in estimator_names():
        config = ReplayConfig(sequence=args.sequence, ground_truth=args.ground_truth, imu=args.imu,
                              duration_s=args.duration_s, seed=args.seed, estimator=name)
        s = run_replay(config).summary
        rows.append(s)
        print(f"{name:<10} {s['ate_m']:>9.3f} {s['ate_se3_m']:>14.3f} {s['rpe_t_m']:>9.4f} {s['wall_s']:>9.2f}")
    return rows


if __name__ == "__main__":
    main()
