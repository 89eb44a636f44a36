"""Swap estimators in one closed-loop experiment: hover with each estimator in the loop, per scenario.

    python examples/hover_estimators.py [--seconds 30] [--estimators truth imu eskf ekf graph] [--seeds 0 1 2]
    python examples/hover_estimators.py --estimators eskf --option quantization_aware=true --seeds 0 1 2 3 4

Prints RMS distance to the target after a 5 s settle, the max, and each estimator's ATE; rows are appended
to ``--out`` (JSONL) as they finish. The seeds of one scenario and estimator fly at once in the batched vector env
(``toa5g.env.fly_hovers``: the same flights as one at a time).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from toa5g import progress_bar, results_dir
from toa5g.cli import parse_options
from toa5g.env import HoverConfig, fly_hovers, format_flights


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--estimators", nargs="+", default=["truth", "imu", "eskf", "ekf", "graph"])
    parser.add_argument("--scenarios", nargs="+", default=["mmmagic", "3gpp", "industrial"])
    parser.add_argument("--radio", default="quantized", choices=("gaussian", "quantized", "signal"))
    parser.add_argument("--detector", default="paper", help="ToA detector of --radio signal")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="estimator option for every flight (as toa5g hover --option)")
    parser.add_argument("--out", type=Path, default=results_dir() / "hover.jsonl",
                        help="JSONL rows, appended as they finish [default: %(default)s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    options = parse_options(args.option)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    total = len(args.scenarios) * len(args.estimators) * len(args.seeds)
    with open(args.out, "a") as sink, progress_bar(total, "hover flights", "flight", not args.no_progress) as bar:
        for scenario in args.scenarios:
            for name in args.estimators:
                config = HoverConfig(estimator=name, scenario=scenario, radio=args.radio,
                                     detector=args.detector if args.radio == "signal" else "paper",
                                     duration_s=args.seconds, estimator_options=options)
                for r in fly_hovers(config, args.seeds):
                    sink.write(json.dumps(r) + "\n")
                    rows.append(r)
                sink.flush()
                bar.update(len(args.seeds))
    label = " ".join(args.option) or "default options"
    radio = args.radio + (f"/{args.detector}" if args.radio == "signal" else "")
    print(format_flights(rows, f"hover {args.seconds:g} s, 5 BS, {radio} ranges, {label}: geometric controller "
                               "on the estimate"))
    return rows


if __name__ == "__main__":
    main()
