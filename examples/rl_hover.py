"""Train a hover policy with PPO (Stable-Baselines3) and evaluate it with the ESKF in the loop.

    pip install "toa5g[rl]"
    python examples/rl_hover.py [--timesteps 100000] [--eval-episodes 10] [--out DIR]

Two policies are trained on ``ToA5GHover-v0`` with ``action="setpoint"`` (the policy moves the target the
geometric controller flies to, a residual on the controller): one on the privileged ``observation="truth"`` (the
controller then flies on the truth too), one with the default ESKF in the loop (``observation="estimate"``). Both,
and the controller alone (zero actions), are then evaluated with the ESKF in the loop on the same seeds, which no
training episode used: mean episode return, RMS distance to the target after the first 2 s, episodes that ended
early. The models are saved in ``--out`` (default under ``toa5g.results_dir()``); the table goes to stdout.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import toa5g
from toa5g import results_dir

EVAL_SEED0 = 10_000
"""Evaluation episodes use seeds from here on; training episodes come from the training seed's own stream."""


def make_env(observation: str, estimator: str, seconds: float) -> gym.Env:
    return gym.make("ToA5GHover-v0", estimator=estimator, observation=observation, action="setpoint",
                    episode_s=seconds)


def evaluate(policy, episodes: int, seconds: float) -> dict:
    """Episodes with the ESKF in the loop; ``policy(obs)`` gives the action (None: zero actions)."""
    env = make_env("estimate", "eskf", seconds)
    returns, errors, early = [], [], 0
    for k in range(episodes):
        obs, info = env.reset(seed=EVAL_SEED0 + k)
        total, err = 0.0, []
        while True:
            action = np.zeros(4, np.float32) if policy is None else policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            if info["t"] >= 2.0:
                err.append(-info["reward_terms"]["position"])
            if terminated or truncated:
                early += bool(terminated)
                break
        returns.append(total)
        errors.append(math.sqrt(float(np.mean(np.square(err)))) if err else math.nan)
    env.close()
    return {"return": float(np.mean(returns)), "rms_m": float(np.nanmean(errors)), "ended_early": early,
            "episodes": episodes}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=100_000, help="PPO steps per policy [default: 100000]")
    parser.add_argument("--seconds", type=float, default=10.0, help="episode length [s] [default: 10]")
    parser.add_argument("--envs", type=int, default=4, help="parallel envs per training (one process)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=results_dir() / "rl_hover", help="[default: %(default)s]")
    args = parser.parse_args(argv)
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError:
        parser.exit(2, 'this example needs Stable-Baselines3 and PyTorch: pip install "toa5g[rl]"\n')
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [{"policy": "controller alone (zero actions)", "train_s": 0.0,
             **evaluate(None, args.eval_episodes, args.seconds)}]
    for observation, estimator in (("truth", "truth"), ("estimate", "eskf")):
        vec = make_vec_env(lambda o=observation, e=estimator: make_env(o, e, args.seconds), n_envs=args.envs,
                           seed=args.seed)
        model = PPO("MlpPolicy", vec, seed=args.seed, n_steps=1024, batch_size=256, learning_rate=3e-4,
                    verbose=0, device="cpu")
        start = time.perf_counter()
        model.learn(total_timesteps=args.timesteps)
        train_s = time.perf_counter() - start
        model.save(args.out / f"ppo_{observation}")
        vec.close()
        result = evaluate(lambda obs, m=model: m.predict(obs, deterministic=True)[0], args.eval_episodes,
                          args.seconds)
        rows.append({"policy": f"PPO trained on observation={observation!r} ({estimator})", "train_s": train_s,
                     **result})
    print(f"# Hover policies, evaluated with the ESKF in the loop ({args.eval_episodes} episodes of "
          f"{args.seconds:g} s, seeds {EVAL_SEED0}..; toa5g {toa5g.__version__}, {args.timesteps} PPO steps each)")
    print("| policy | mean return | RMS to target after 2 s [m] | ended early | training wall [s] |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['return']:.1f} | {r['rms_m']:.3f} | {r['ended_early']}/{r['episodes']} | "
              f"{r['train_s']:.0f} |")
    return rows


if __name__ == "__main__":
    main()
