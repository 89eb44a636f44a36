"""Track a reference with each estimator in the loop: a EuRoC ground truth (the card's "follow EuRoC" mode)
or a built-in trajectory, per scenario.

    python examples/track_estimators.py --reference ~/data/euroc/V1_01_easy   # its ground truth is found by itself
    python examples/track_estimators.py --estimators truth eskf --scenarios mmmagic --seconds 30
    python examples/track_estimators.py --reference builtin:figure8 --radio signal --detector refined --seeds 0 1 2

Prints the RMS tracking error after a 5 s settle beside each estimator's ATE over the flight; rows are
appended to ``--out`` (JSONL) as they finish.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from toa5g import progress_bar, results_dir
from toa5g.cli import gains_from
from toa5g.env import TrackConfig, fly_track, format_flights


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference", default="builtin:lissajous", help="builtin:NAME or a EuRoC ASL folder")
    parser.add_argument("--ground-truth", default=None, help="ground-truth file for the folder")
    parser.add_argument("--estimators", nargs="+", default=["truth", "eskf", "ekf", "graph"])
    parser.add_argument("--scenarios", nargs="+", default=["mmmagic", "3gpp", "industrial"])
    parser.add_argument("--radio", default="quantized", choices=("gaussian", "quantized", "signal"))
    parser.add_argument("--detector", default="paper", help="ToA detector of --radio signal")
    parser.add_argument("--seconds", type=float, default=None, help="flight time [s] (default: the whole reference)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--gain", action="append", default=[], metavar="KEY=VALUE",
                        help="controller setting for every flight (as toa5g track --gain)")
    parser.add_argument("--out", type=Path, default=results_dir() / "track.jsonl",
                        help="JSONL rows, appended as they finish [default: %(default)s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    gains = gains_from(args.gain)
    detector = {"detector": args.detector} if args.radio == "signal" else {}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    total = len(args.scenarios) * len(args.estimators) * len(args.seeds)
    with open(args.out, "a") as sink, progress_bar(total, "track flights", "flight", not args.no_progress) as bar:
        for scenario in args.scenarios:
            for name in args.estimators:
                for seed in args.seeds:
                    r = fly_track(TrackConfig(reference=args.reference, ground_truth=args.ground_truth, estimator=name,
                                              scenario=scenario, radio=args.radio, duration_s=args.seconds, seed=seed,
                                              **detector), gains=gains)
                    sink.write(json.dumps(r) + "\n")
                    sink.flush()
                    bar.update()
                    rows.append(r)
    radio = args.radio + (f"/{args.detector}" if detector else "")
    print(format_flights(rows, f"track {Path(args.reference).name}, 5 BS, {radio} ranges: "
                               "geometric controller on the estimate"))
    return rows


if __name__ == "__main__":
    main()
