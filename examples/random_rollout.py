"""A plain Gymnasium rollout of ``ToA5GHover-v0``: random or zero actions, any action interface.

    python examples/random_rollout.py [--policy random|zero] [--action setpoint|ctbr|motors] [--episodes 3]

Zero setpoint actions hover with the built-in controller; random actions show how the episode ends
(``info["reason"]``) and what the reward terms look like. Prints one line per episode.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np

import toa5g  # noqa: F401  (registers the environments)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", choices=("random", "zero"), default="random")
    parser.add_argument("--action", choices=("setpoint", "ctbr", "motors"), default="setpoint")
    parser.add_argument("--estimator", default="eskf")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0, help="episode time limit [s]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    env = gym.make("ToA5GHover-v0", estimator=args.estimator, action=args.action, episode_s=args.seconds)
    env.action_space.seed(args.seed)
    rows = []
    for episode in range(args.episodes):
        _, info = env.reset(seed=args.seed + episode)
        total, terms, steps = 0.0, {}, 0
        while True:
            action = env.action_space.sample() if args.policy == "random" else np.zeros(4, np.float32)
            _, reward, terminated, truncated, info = env.step(action)
            total += reward
            steps += 1
            for k, v in info["reward_terms"].items():
                terms[k] = terms.get(k, 0.0) + v
            if terminated or truncated:
                break
        row = {"episode": episode, "steps": steps, "return": total, "terms": terms, "terminated": terminated,
               "reason": info["reason"] or "time limit", "estimator_error_m": info["position_error_m"]}
        rows.append(row)
        parts = " ".join(f"{k} {v:+.1f}" for k, v in terms.items())
        err = "diverged" if not math.isfinite(row["estimator_error_m"]) else f"{row['estimator_error_m']:.2f} m"
        print(f"episode {episode}: {steps} steps, return {total:+.1f} ({parts}), ended by {row['reason']}, "
              f"estimator error at the end {err}")
    env.close()
    return rows


if __name__ == "__main__":
    main()
