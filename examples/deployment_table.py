"""NLOS in your own site: replay flights in deployments with obstacles beside the same flights in the paper's site.

    python examples/deployment_table.py                       # the README's table: the factory and a lab file
    python examples/deployment_table.py --pairs builtin:factory-aisle=my_site.toml --estimators eskf --seconds 30

Each (flight, deployment) pair gives two rows, the site and the same flight in ``--compare`` (default the paper's
5 BS): the share of ranges whose link the obstacles blocked (and per BS), the range error RMS on LOS and NLOS
links, and each estimator's online and smoothed ATE. ``lab`` names the README's lab (the deployments issue's
example file with five BS and one 20 dB wall), written beside ``--out``. Rows are appended to ``--out`` (JSONL) as
they finish.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from toa5g import progress_bar, results_dir
from toa5g.env import ReplayConfig, run_replay
from toa5g.radio import get_deployment

LAB = {"name": "lab", "scenario": "3gpp", "room": {"min": [-4.0, -4.0, 0.0], "max": [4.0, 4.0, 3.5]},
       "bs": [{"id": "north", "position": [0.0, 4.5, 3.0]}, {"id": "east", "position": [4.5, 0.0, 2.5]},
              {"id": "south", "position": [0.0, -4.5, 2.8]}, {"id": "west", "position": [-4.5, 0.5, 2.0]},
              {"id": "ceiling", "position": [1.0, 1.0, 3.4]}],
       "obstacle": [{"kind": "box", "center": [0.0, 3.0, 1.5], "half_size": [2.0, 0.1, 1.5],
                     "penetration_loss_db": 20.0}]}
"""The lab of the README: the deployments issue's example file with five BS and its one wall."""


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", nargs="+", default=["builtin:factory-aisle=factory", "builtin:factory-loop=factory",
                                                        "builtin:lissajous=lab", "builtin:circle=lab"],
                        metavar="FLIGHT=DEPLOYMENT", help="flights and the site each is flown in (lab: the README's "
                        "lab file); each is also flown in the comparison site")
    parser.add_argument("--compare", default="paper:5", help="the site every flight is also flown in")
    parser.add_argument("--estimators", nargs="+", default=["eskf", "graph"])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=results_dir() / "deployments.jsonl",
                        help="JSONL rows, appended as they finish [default: %(default)s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none without a terminal)")
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    lab = args.out.parent / "lab.json"
    lab.write_text(json.dumps(LAB, indent=2) + "\n")
    rows = []
    total = 2 * len(args.pairs)
    with open(args.out, "a") as sink, progress_bar(total, "sites", "site", not args.no_progress) as bar:
        for pair in args.pairs:
            flight, sep, site = pair.partition("=")
            if not sep:
                raise SystemExit(f"--pairs expects FLIGHT=DEPLOYMENT, got {pair!r}")
            for deployment in (str(lab) if site == "lab" else site, args.compare):
                row = {"flight": flight, "deployment": get_deployment(deployment).name}
                for estimator in args.estimators:
                    s = run_replay(ReplayConfig(sequence=flight, deployment=deployment, estimator=estimator,
                                                duration_s=args.seconds, seed=args.seed)).summary
                    row.update(nlos_fraction=s["nlos_fraction"], nlos_fraction_per_bs=s["nlos_fraction_per_bs"],
                               range_error=s["range_error"], **{f"{estimator}_ate_m": s["ate_m"],
                                                                f"{estimator}_ate_smoothed_m": s["ate_smoothed_m"],
                                                                f"{estimator}_refused": (s["rejected_nlos_fraction"],
                                                                                         s["rejected_los_fraction"])})
                sink.write(json.dumps(row) + "\n")
                sink.flush()
                bar.update()
                rows.append(row)
    print(format_rows(rows, args.estimators))
    return rows


def format_rows(rows: list[dict], estimators: list[str]) -> str:
    """The README's table: NLOS share, range error LOS / NLOS, each estimator's ATE online / smoothed and the shares
    of the NLOS and of the LOS ranges it refused."""
    head = " | ".join(f"{e} ATE online / smoothed [m] | {e} refused NLOS / LOS" for e in estimators)
    lines = [f"| flight | deployment | NLOS share of ranges | NLOS share per BS | range error RMS LOS / NLOS [m] | "
             f"{head} |", "|---|---|---|---|---|" + "---|---|" * len(estimators)]
    for r in rows:
        los, nlos = r["range_error"].get("los"), r["range_error"].get("nlos")
        per_bs = " ".join(f"{x:.2f}" for x in r["nlos_fraction_per_bs"])
        errors = f"{los['rms_m']:.2f} / " + (f"{nlos['rms_m']:.1f}" if nlos else "–")
        ates = " | ".join(f"{r[f'{e}_ate_m']:.3f} / " + ("–" if r[f"{e}_ate_smoothed_m"] is None
                                                          else f"{r[f'{e}_ate_smoothed_m']:.3f}")
                          + " | " + " / ".join("–" if x is None else f"{100 * x:.0f} %" for x in r[f"{e}_refused"])
                          for e in estimators)
        lines.append(f"| {r['flight'].removeprefix('builtin:')} | {r['deployment']} | "
                     f"{100 * r['nlos_fraction']:.0f} % | {per_bs} | {errors} | {ates} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
