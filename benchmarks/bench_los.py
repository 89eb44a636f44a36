"""Line-of-sight cost: a replay in a deployment with obstacles against the same replay with them removed.

    python benchmarks/bench_los.py [--deployment factory] [--sequence builtin:factory-aisle] [--repeats 3] [--quick]

Both runs are the same flight, base stations, radio and estimator, interleaved round by round (this machine's
speed drifts within seconds); the obstacle run ray-casts every UE → BS link at every ToA epoch in the deployment's
MuJoCo scene (``SceneLineOfSight``) and draws the NLOS excess of the blocked ones. The table gives the ray casting's
own wall time as a share of its replay (the run's ``los_s`` / ``wall_s``) and the two replays' wall-time ratio,
medians over the rounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_line

from toa5g.env import ReplayConfig, run_replay
from toa5g.radio import get_deployment


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--deployment", default="factory")
    parser.add_argument("--sequence", default="builtin:factory-aisle")
    parser.add_argument("--estimator", default="eskf")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="20 s of the flight, 1 round (CI smoke)")
    args = parser.parse_args(argv)
    site = get_deployment(args.deployment)
    clear = dataclasses.replace(site, name=f"{site.name} without obstacles", obstacles=())
    duration = 20.0 if args.quick else None
    rounds = 1 if args.quick else args.repeats

    print(machine_line())
    runs: dict[str, list[dict]] = {"obstacles": [], "clear": []}
    for _ in range(rounds):
        for key, deployment in (("obstacles", site), ("clear", clear)):
            config = ReplayConfig(sequence=args.sequence, deployment=deployment, estimator=args.estimator,
                                  duration_s=duration)
            runs[key].append(run_replay(config).summary)
    s = runs["obstacles"][0]
    share = np.median([r["los_s"] / r["wall_s"] for r in runs["obstacles"]])
    ratio = np.median([a["wall_s"] / b["wall_s"] for a, b in zip(runs["obstacles"], runs["clear"], strict=True)])
    links = s["n_ranges"]
    los_s = float(np.median([r["los_s"] for r in runs["obstacles"]]))
    print(f"{site.describe()}; {s['sequence']}, {s['duration_s']:.0f} s, {links} links cast, "
          f"{100 * s['nlos_fraction']:.0f} % NLOS; {rounds} round(s)")
    print()
    print("| replay | wall [s] | ray casting [s] | ray casting / replay wall | µs per link | "
          "× replay without obstacles |")
    print("|---|---|---|---|---|---|")
    wall = np.median([r["wall_s"] for r in runs["obstacles"]])
    print(f"| {site.name} ({len(site.obstacles)} obstacles) | {wall:.2f} | {los_s:.3f} | {100 * share:.1f} % | "
          f"{los_s / links * 1e6:.1f} | {ratio:.3f} |")
    print(f"| {clear.name} | {np.median([r['wall_s'] for r in runs['clear']]):.2f} | 0 | – | – | 1 |")


if __name__ == "__main__":
    main()
