"""Synthetic vs real EuRoC IMU: high-frequency std per axis and the real − synthetic residual.

    python benchmarks/imu_validation.py [--euroc DIR] [--sequences V1_03_difficult V2_02_medium]

HF std is the std of the signal minus its 55 ms centred moving average. The residual compares the
real IMU with the noise-free synthetic one (MuJoCo replay of the smoothed ground truth): its mean is
the bias, its std the vibration and the model error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import DEFAULT_EUROC, machine_line

from toa5g.env import ImuNoiseModel, QuadrotorPhysics, SplineMotion, hf_std, load_euroc


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--euroc", type=Path, default=DEFAULT_EUROC)
    parser.add_argument("--sequences", nargs="+", default=["V1_03_difficult", "V2_02_medium"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(machine_line())
    print("| sequence | axis | real HF std | synthetic HF std | ratio | residual mean | residual std |")
    print("|---|---|---|---|---|---|---|")
    physics = QuadrotorPhysics()
    for name in args.sequences:
        seq = load_euroc(args.euroc / name)
        ideal = physics.ideal_imu(SplineMotion(seq.ground_truth).evaluate(seq.imu.t))
        synthetic, _ = ImuNoiseModel().apply(ideal, np.random.default_rng(args.seed))
        for sensor, unit, real, syn, clean in (
            ("gyro", "rad/s", seq.imu.w_WB_B, synthetic.w_WB_B, ideal.w_WB_B),
            ("accel", "m/s²", seq.imu.aproper_WB_B, synthetic.aproper_WB_B, ideal.aproper_WB_B),
        ):
            r_hf, s_hf = hf_std(real, 200.0), hf_std(syn, 200.0)
            res = real - clean
            for k, axis in enumerate("xyz"):
                print(f"| {name} | {sensor} {axis} [{unit}] | {r_hf[k]:.4f} | {s_hf[k]:.4f} | "
                      f"{s_hf[k] / r_hf[k]:.2f} | {res[:, k].mean():+.4f} | {res[:, k].std():.4f} |")


if __name__ == "__main__":
    main()
