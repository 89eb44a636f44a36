"""Collect closed-loop rollouts on Ray: every worker steps its own vector env of ToA5GHover-v0 (or ToA5GTrack-v0).

    python examples/ray_rollouts.py --workers 2 --envs-per-worker 64 --steps 500 --out rollouts.npz
    python examples/ray_rollouts.py --address auto ...     # the same on a running Ray cluster (toa5g on every node)
    python examples/ray_rollouts.py --local ...            # no Ray: the same workers one after the other, here

Vehicle j of worker w is seeded ``seed + w·envs_per_worker + j``, so the arrays do not depend on where or in which
order the workers ran (``--local`` gives the same bytes). Each worker runs one batched vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point")``: all its vehicles per call; ``--vectorization sync``
for Gymnasium's ``SyncVectorEnv``, the same numbers while no vehicle crashes) through Gymnasium's autoresets: the
workers shard the vehicles over processes and machines. Saved (``--out``, one .npz written whole by rename):
``obs`` (steps + 1, N, 19), ``action`` (steps, N, 4), ``reward``, ``terminated``, ``truncated`` and
``position_error_m`` (steps, N), N = workers × envs per worker. Prints the throughput in simulated
vehicle-seconds per wall second.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import toa5g
from toa5g._backends import BackendError, execute
from toa5g.radio import atomic_output


def collect(env_id: str, num_envs: int, steps: int, seed: int, policy: str, env_kwargs: dict,
            vectorization: str = "vector_entry_point") -> dict[str, np.ndarray]:
    """One worker's rollout: ``steps`` steps of ``num_envs`` vehicles seeded ``seed, seed + 1, ...``."""
    toa5g.register_envs()  # a Ray worker gets this function by value, not this module's imports' side effects
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=vectorization, **env_kwargs)
    obs, _ = envs.reset(seed=seed)
    envs.action_space.seed(seed)
    out = {"obs": [obs], "action": [], "reward": [], "terminated": [], "truncated": [], "position_error_m": []}
    for _ in range(steps):
        action = envs.action_space.sample() if policy == "random" else np.zeros((num_envs, 4), np.float32)
        obs, reward, terminated, truncated, info = envs.step(action)
        for key, value in (("obs", obs), ("action", action), ("reward", reward), ("terminated", terminated),
                           ("truncated", truncated), ("position_error_m", info["position_error_m"])):
            out[key].append(value)
    envs.close()
    return {key: np.array(value) for key, value in out.items()}


def collect_job(job: tuple) -> dict[str, np.ndarray]:
    """``collect`` of one job tuple (the form a backend hands its task)."""
    return collect(*job)


def main(argv: list[str] | None = None) -> dict[str, np.ndarray]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="ToA5GHover-v0", choices=("ToA5GHover-v0", "ToA5GTrack-v0"))
    parser.add_argument("--workers", type=int, default=2, help="Ray tasks, one vector env each")
    parser.add_argument("--envs-per-worker", type=int, default=4)
    parser.add_argument("--vectorization", choices=("vector_entry_point", "sync"), default="vector_entry_point",
                        help="each worker's vector env: the batched one (default) or Gymnasium's SyncVectorEnv")
    parser.add_argument("--steps", type=int, default=500, help="steps per vehicle (100 Hz: 500 = 5 s)")
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length [s] (autoreset after)")
    parser.add_argument("--estimator", default="eskf")
    parser.add_argument("--policy", choices=("zero", "random"), default="zero",
                        help="zero setpoints (hold the target with the built-in controller) or random actions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--address", default=None, help="Ray cluster address (auto, ray://host:10001); "
                                                        "default: start a local instance")
    parser.add_argument("--local", action="store_true", help="no Ray: run the workers here, one after the other")
    parser.add_argument("--out", type=Path, default=None, help="write the rollouts to this .npz")
    args = parser.parse_args(argv)
    for name in ("workers", "envs_per_worker", "steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.out is not None and not args.out.parent.is_dir():
        parser.error(f"--out: the folder {args.out.parent} does not exist")
    kwargs = {"estimator": args.estimator, "episode_s": args.seconds}
    jobs = [(args.env, args.envs_per_worker, args.steps, args.seed + w * args.envs_per_worker, args.policy, kwargs,
             args.vectorization) for w in range(args.workers)]
    start = time.perf_counter()
    parts: list = [None] * len(jobs)
    try:  # the sweep's backends: Ray (a local instance, or the cluster at --address), or here one after the other
        for i, part in execute(collect_job, jobs, "serial" if args.local else "ray", args.workers, args.address):
            parts[i] = part
    except BackendError as exc:
        parser.error(f"{exc} (or run with --local)")
    wall = time.perf_counter() - start
    rollouts = {key: np.concatenate([p[key] for p in parts], axis=1) for key in parts[0]}
    n = rollouts["reward"].shape[1]
    ends = int(np.sum(rollouts["terminated"] | rollouts["truncated"]))
    sim_s = n * args.steps / 100.0  # the envs step at 100 Hz by default
    print(f"{args.env}: {n} vehicles ({args.workers} workers × {args.envs_per_worker}), {args.steps} steps each, "
          f"{sim_s:.0f} simulated vehicle-seconds in {wall:.1f} s wall ({sim_s / wall:.0f} per second"
          f"{'' if args.local else ', Ray start included'}); {ends} episodes ended "
          f"({int(rollouts['terminated'].sum())} terminated); mean reward per step "
          f"{rollouts['reward'].mean():+.3f}; median estimator error {np.median(rollouts['position_error_m']):.3f} m")
    if args.out is not None:
        with atomic_output(args.out) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **rollouts)
        print(f"rollouts: {args.out}")
    return rollouts


if __name__ == "__main__":
    main()
