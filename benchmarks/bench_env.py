"""ToA5GHover-v0 speed: simulated seconds per CPU second with IMU + ToA + estimator, vs a bare MuJoCo loop.

Both run the same model at the same 1 kHz physics rate in this process, one thread, in interleaved rounds;
the reset cost is the median of repeated ``reset()`` calls.

    python benchmarks/bench_env.py [--quick]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, set before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine_line, median_time  # noqa: E402

import toa5g  # noqa: E402, F401  (registers ToA5GHover-v0)
from toa5g.env import QuadrotorPhysics, ToA5GHoverEnv  # noqa: E402


def bare_loop(sim_s: float) -> float:
    """CPU seconds for ``sim_s`` of mj_step at hover thrust (no Python work besides the loop)."""
    phys = QuadrotorPhysics()
    phys.reset()
    n = round(sim_s / phys.model.opt.timestep)
    start = time.process_time()
    for _ in range(n):
        mujoco.mj_step(phys.model, phys.data)
    return time.process_time() - start


def env_loop(sim_s: float, estimator: str, radio: str, wrapped: bool = False) -> float:
    """CPU seconds for ``sim_s`` of ToA5GHover-v0 holding its target (``wrapped``: as ``gym.make`` returns it,
    with Gymnasium's order-enforcing and env-checker wrappers)."""
    kwargs = dict(estimator=estimator, radio=radio, episode_s=sim_s + 1.0)
    env = gym.make("ToA5GHover-v0", **kwargs) if wrapped else ToA5GHoverEnv(**kwargs)
    env.reset(seed=0)
    hold = np.zeros(4, dtype=np.float32)
    start = time.process_time()
    for _ in range(round(sim_s * env.unwrapped.control_hz)):
        env.step(hold)
    return time.process_time() - start


CONFIGS = (("truth", "quantized", False), ("eskf", "quantized", False), ("eskf", "quantized", True),
           ("graph", "quantized", False))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (CI smoke)")
    args = parser.parse_args()
    sim_s, repeats = (2.0, 1) if args.quick else (10.0, 5)
    print(f"# ToA5GHover-v0, 1 kHz physics, 100 Hz control, {sim_s:g} s simulated per run, one thread; each of "
          f"{repeats} rounds runs the bare loop, then every env: medians over the rounds, and of each round's "
          "ratio to its own bare loop (this VM's speed drifts within seconds)")
    print(f"# {machine_line()}")
    bare, cpu = [], {config: [] for config in CONFIGS}
    for _ in range(repeats):
        bare.append(bare_loop(sim_s))
        for config in CONFIGS:
            cpu[config].append(env_loop(sim_s, *config))
    print(f"{'loop':72s} {'sim s per CPU s':>16s} {'x slower than bare':>19s}")
    print(f"{'bare MuJoCo mj_step loop':72s} {sim_s / np.median(bare):16.0f} {1.0:19.1f}")
    for (estimator, radio, wrapped), times in cpu.items():
        label = f"env: IMU + {radio} ToA + {estimator}{' (gym.make, with its wrappers)' if wrapped else ''}"
        ratio = np.median(np.array(times) / np.array(bare))
        print(f"{label:72s} {sim_s / np.median(times):16.1f} {ratio:19.2f}")
    env = ToA5GHoverEnv(estimator="eskf")
    reset_s = median_time(lambda: env.reset(seed=1), 5 if args.quick else 20)
    print(f"# reset(): {reset_s * 1e3:.2f} ms median (state write + the episode's IMU noise draw; no recompilation)")


if __name__ == "__main__":
    main()
