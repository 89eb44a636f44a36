"""How well can ANY estimator place a vehicle that does not move, from quantized ToA alone?

With the ``quantized`` range model every range only says which c/fs cell the vehicle is in. For a static
vehicle the measurements never change, so all an estimator can know is the intersection of one cell shell
per BS. Under a uniform prior over a box around the truth, the best (minimum mean-square) estimate is the
centroid of that intersection; its RMS error over random positions and grid phases is the limit printed
here. A hover that is scored against this knows how much of its error is the radio's, not the estimator's.
The paper's BS all sit 1-5 m above a flight volume they are 10-40 m away from, so the shells are nearly
vertical: the vertical error is bounded mostly by the room (the prior box), and the table shows it apart.

    python examples/static_cell_limit.py [--scenarios mmmagic 3gpp industrial] [--bs 2 3 4 5] [--draws 400]

Monte-Carlo: seeded; candidate points are drawn uniformly within ``--box-m`` of each truth horizontally and
over the room's height (0 to ``--ceiling-m``) vertically: a uniform prior over that part of the room.
"""

from __future__ import annotations

import argparse

import numpy as np

from toa5g.radio import BsLayout, get_scenario


def static_limit(scenario: str, n_bs: int, center: np.ndarray, spread_m: float, box_m: float, ceiling_m: float,
                 draws: int, points: int, rng: np.random.Generator) -> np.ndarray:
    """(draws, 3) errors [m] of the intersection centroid for random truths (center ± spread_m per axis)."""
    bs = BsLayout.paper(n_bs).p_WA
    cell = get_scenario(scenario).sample_spacing_m
    errors = np.empty((draws, 3))
    for i in range(draws):
        truth = center + rng.uniform(-spread_m, spread_m, 3)
        phase = rng.uniform(0.0, cell, len(bs))  # the grid phase of each BS, as the range model draws it
        measured = np.floor((np.linalg.norm(truth - bs, axis=1) + phase) / cell)
        cloud = np.column_stack([truth[:2] + rng.uniform(-box_m, box_m, (points, 2)),
                                 rng.uniform(0.0, ceiling_m, points)])
        cells = np.floor((np.linalg.norm(cloud[:, None, :] - bs[None], axis=2) + phase) / cell)
        inside = cloud[np.all(cells == measured, axis=1)]
        errors[i] = inside.mean(axis=0) - truth
    return errors


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios", nargs="+", default=["mmmagic", "3gpp", "industrial"])
    parser.add_argument("--bs", type=int, nargs="+", default=[5])
    parser.add_argument("--center", type=float, nargs=3, default=[0.0, 0.0, 1.0], help="hover point [m]")
    parser.add_argument("--spread-m", type=float, default=0.3, help="truths drawn in center ± this, per axis")
    parser.add_argument("--box-m", type=float, default=3.0, help="horizontal half-width of the prior box [m]")
    parser.add_argument("--ceiling-m", type=float, default=4.0, help="room height: the prior box spans 0..this [m]")
    parser.add_argument("--draws", type=int, default=200)
    parser.add_argument("--points", type=int, default=400_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows = []
    print(f"# static position limit from quantized ToA alone: centroid of the cell intersection, {args.draws} draws, "
          f"seed {args.seed}")
    print(f"# prior: uniform within ±{args.box_m:g} m horizontally and over 0..{args.ceiling_m:g} m vertically")
    print("| scenario | BS | cell [m] | RMS 3D [m] | RMS horizontal [m] | RMS vertical [m] | 90 % 3D [m] |")
    print("|---|---|---|---|---|---|---|")
    for scenario in args.scenarios:
        cell = get_scenario(scenario).sample_spacing_m
        for n_bs in args.bs:
            e = static_limit(scenario, n_bs, np.array(args.center), args.spread_m, args.box_m, args.ceiling_m,
                             args.draws, args.points, rng)
            norm = np.linalg.norm(e, axis=1)
            row = {"scenario": scenario, "bs": n_bs, "cell_m": cell, "rms_m": float(np.sqrt(np.mean(norm ** 2))),
                   "rms_horizontal_m": float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
                   "rms_vertical_m": float(np.sqrt(np.mean(e[:, 2] ** 2))), "p90_m": float(np.percentile(norm, 90))}
            rows.append(row)
            print(f"| {scenario} | {n_bs} | {cell:.3f} | {row['rms_m']:.3f} | {row['rms_horizontal_m']:.3f} | "
                  f"{row['rms_vertical_m']:.3f} | {row['p90_m']:.3f} |")
    return rows


if __name__ == "__main__":
    main()
