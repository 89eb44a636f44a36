"""``toa5g sweep`` and ``toa5g report``: the command lines of :mod:`toa5g.sweep` and :mod:`toa5g.report`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from toa5g._backends import BACKENDS, check_backend  # standard library only: cheap for every toa5g command

GRID_KEYS = ("sequences", "euroc", "imu", "deployments", "scenarios", "bs", "estimators", "radio", "detectors",
             "measurements", "channel", "quadriga", "seeds", "option", "duration_s")
RUN_KEYS = ("out", "backend", "workers", "address")
CONFIG_KEYS = (*GRID_KEYS, *RUN_KEYS, "paper", "options")
LIST_KEYS = ("sequences", "imu", "deployments", "scenarios", "estimators", "radio", "detectors", "measurements", "bs",
             "seeds", "option")
"""The keys that hold lists (a single value is a list of one)."""


def _items(kind: type = str):
    """An argparse type for comma-separated lists (``--bs 2,3,4,5``; spaces work too)."""

    def parse(text: str) -> list:
        try:
            return [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__} values, got {text!r}") from None

    return parse


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="run a grid of replays (resumable, parallel, Ray) and write the paper-layout report",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run sequences × scenarios × BS counts × estimators × radio models × seeds; each finished run "
                    "is appended to OUT/records.jsonl at once, a rerun skips the finished ones, a failing run is "
                    "recorded with its error. Then OUT/report.md, table.csv, timing.csv and figures.",
        epilog="examples:\n"
               "  toa5g sweep --paper --euroc ~/data/euroc --out results/paper\n"
               "  toa5g sweep --sequences ~/data/euroc/V1_01_easy --scenarios mmmagic --bs 4,5 "
               "--estimators eskf,graph --seeds 0,1,2 --option eskf:zupt=false --out results/v101\n"
               "  toa5g sweep --config sweep.toml --backend ray --address auto")
    g = p.add_argument_group("grid (flags override --config, which overrides --paper)")
    g.add_argument("--paper", action="store_true",
                   help="the paper's grid: 6 EuRoC sequences × 3 scenarios × 2..5 BS × graph/eskf, real IMU, "
                        "quantized ToA; runs on the sequences found under --euroc")
    g.add_argument("--config", type=Path, default=None, help="a TOML, YAML or JSON file with these keys: "
                   + ", ".join(CONFIG_KEYS))
    g.add_argument("--euroc", default=None, help="folder of EuRoC sequences named by --sequences "
                   "[default: $TOA5G_EUROC_DIR]")
    g.add_argument("--sequences", nargs="+", type=_items(), default=None, metavar="PATH|NAME",
                   help="EuRoC ASL folders, names inside --euroc, or builtin:NAME (with --imu sim)")
    g.add_argument("--imu", nargs="+", type=_items(), default=None, help="real and/or sim [default: real]")
    g.add_argument("--deployments", nargs="+", type=_items(), default=None, metavar="NAME|FILE",
                   help="sites: built-in names (paper, factory) or deployment files; the report groups rows by "
                        "deployment [default: paper]")
    g.add_argument("--scenarios", nargs="+", type=_items(), default=None,
                   help="industrial, 3gpp, mmmagic [default: the deployment's; paper: all three]")
    g.add_argument("--bs", nargs="+", type=_items(int), default=None,
                   help="BS counts (the first K of each deployment) [default: all; paper: 2,3,4,5]")
    g.add_argument("--estimators", nargs="+", type=_items(), default=None, help="[default: graph,eskf]")
    g.add_argument("--radio", nargs="+", type=_items(), default=None,
                   help="gaussian, quantized, signal [default: the deployment's; paper: quantized]")
    g.add_argument("--detectors", nargs="+", type=_items(), default=None, help="ToA detectors of --radio signal")
    g.add_argument("--measurements", nargs="+", type=_items(), default=None,
                   help="what the ranges measure: toa, pseudorange, tdoa, rtt; the report groups rows by it "
                        "[default: toa]")
    g.add_argument("--channel", choices=("model", "quadriga"), default=None,
                   help="--radio signal channels: generated, or stored files under --quadriga")
    g.add_argument("--quadriga", default=None, help="stored channels, <SEQUENCE>/<MODEL>.npz "
                   "[default: $TOA5G_QUADRIGA_DIR]")
    g.add_argument("--seeds", nargs="+", type=_items(int), default=None, help="[default: 0]")
    g.add_argument("--option", action="append", default=None, metavar="[ESTIMATOR:]KEY=VALUE",
                   help="estimator option for every run, or for one estimator (eskf:zupt=false); repeatable")
    g.add_argument("--duration-s", type=float, default=None, help="crop every run to its first seconds")
    r = p.add_argument_group("execution")
    r.add_argument("--out", default=None, help="results folder (records.jsonl, runs/, report); required")
    r.add_argument("--backend", choices=BACKENDS, default=None,
                   help="[default: process, one worker per core]")
    r.add_argument("--workers", type=int, default=None,
                   help="parallel runs [default: all cores here; with --address, the cluster's CPUs]")
    r.add_argument("--address", default=None, help="Ray cluster address (auto, ray://HOST:10001); "
                   "without it --backend ray starts a local Ray instance")
    r.add_argument("--retry-failed", action="store_true", help="rerun the runs whose last record is an error")
    r.add_argument("--dry-run", action="store_true", help="list the runs and what is already done, run nothing")
    r.add_argument("--no-progress", action="store_true", help="no progress bar (there is none without a terminal)")
    r.add_argument("--export-dir", default=None, metavar="DIR",
                   help="also export every run that runs now to DIR/<run_id>/ (a EuRoC-style folder with its ranges "
                        "and TUM tracks, as toa5g export writes)")
    r.add_argument("--rrd-dir", default=None, metavar="DIR",
                   help="also write every run that runs now as a Rerun recording DIR/<run_id>.rrd")
    r.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    _report_arguments(p)

    q = sub.add_parser("report", help="write the paper-layout report of a sweep folder",
                       description="Markdown and CSV tables in the paper's layout with the paper's values and our "
                                   "ratios, the timing table, bounds, and figures, from OUT/records.jsonl.")
    q.add_argument("folder", help="the --out folder of a toa5g sweep")
    _report_arguments(q)


def _report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--evaluate", choices=("paper", "online", "smoothed"), default="paper",
                   help="paper: ESKF online, graph smoothed, as the paper scores them [default: %(default)s]")
    p.add_argument("--paper-results", default=None, metavar="CSV", help="the paper's results table "
                   "[default: the packaged copy]")
    p.add_argument("--paper-timing", default=None, metavar="CSV", help="the paper's timing table "
                   "[default: the packaged copy]")
    p.add_argument("--no-figures", action="store_true", help="tables only")


def _flatten(value: Any) -> Any:
    """``nargs="+"`` of comma lists → one flat list; other values as they are."""
    if not isinstance(value, list):
        return value
    return [x for part in value for x in (part if isinstance(part, list) else [part])]


def _config_specs() -> dict:
    """The type of each config key's value (of each item, for the list keys)."""
    from toa5g.radio import Spec
    from toa5g.radio._schema import positive

    text = Spec(str)
    specs = {key: text for key in CONFIG_KEYS}
    specs.update(bs=Spec(int, 2, 64), seeds=Spec(int, 0), duration_s=positive("s"),
                 workers=Spec(int, 1, 1024), backend=Spec(str, choices=BACKENDS), paper=Spec(bool),
                 channel=Spec(str, choices=("model", "quadriga")), options=Spec(object))
    return specs


def load_config(path: Path) -> dict[str, Any]:
    """A sweep config file (TOML, YAML or JSON, by suffix) as a dict of the known keys, each value checked."""
    from toa5g.radio import check_option
    from toa5g.radio._files import parse_config_text

    if not path.is_file():
        raise FileNotFoundError(f"--config {path}: no such file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"--config {path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    try:
        data = parse_config_text(path, text)
    except ValueError as exc:  # names the file and where the syntax broke
        raise ValueError(f"--config {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path}: expected a table of keys, got {type(data).__name__}")
    data = {str(k).replace("-", "_"): v for k, v in data.items()}  # duration-s as the flag, or duration_s
    unknown = sorted(set(data) - set(CONFIG_KEYS))
    if unknown:
        from toa5g.radio._errors import unknown_name

        raise unknown_name(f"key in {path.name}:", unknown[0], CONFIG_KEYS)
    specs, owner = _config_specs(), f"--config {path}:"
    for key, value in data.items():
        if key in LIST_KEYS:
            items = value if isinstance(value, list) else [value]
            data[key] = [check_option(owner, key, item, specs[key]) for item in items]
        else:
            data[key] = check_option(owner, key, value, specs[key])
    if not isinstance(data.get("options", {}), dict) or not all(
            isinstance(v, dict) for v in data.get("options", {}).values()):
        raise ValueError(f"{owner} options must be a table of estimator tables (options.eskf.zupt = true), "
                         f"got {data['options']!r}")
    return data


def _grid(args: argparse.Namespace, config: dict[str, Any]):
    from toa5g.sweep import SweepGrid, split_options

    def pick(name: str) -> Any:
        flag = _flatten(getattr(args, name))
        return flag if flag is not None else config.get(name)

    options = split_options(pick("option") or [])
    for scope, values in (config.get("options") or {}).items():  # TOML/YAML: options = {eskf = {zupt = true}}
        options.setdefault(scope, {}).update({k: v for k, v in values.items() if k not in options.get(scope, {})})
    fields: dict[str, Any] = {
        "euroc": pick("euroc") or os.environ.get("TOA5G_EUROC_DIR"),
        "quadriga": pick("quadriga") or os.environ.get("TOA5G_QUADRIGA_DIR"),
        "options": options, "duration_s": pick("duration_s"), "channel": pick("channel")}
    for name, key, kind in (("sequences", "sequences", str), ("imu", "imu", str),
                            ("deployments", "deployments", str), ("scenarios", "scenarios", str),
                            ("bs", "bs", int), ("estimators", "estimators", str), ("radio", "radios", str),
                            ("detectors", "detectors", str), ("measurements", "measurements", str),
                            ("seeds", "seeds", int)):
        value = pick(name)
        if value is not None:
            fields[key] = tuple(kind(v) for v in value)
    fields = {k: v for k, v in fields.items() if v is not None}
    if args.paper or config.get("paper"):
        return SweepGrid.paper(**fields)
    if "sequences" not in fields:
        raise ValueError("toa5g sweep needs --sequences (or --paper, or a --config with sequences)")
    return SweepGrid(**fields)


def run_sweep_command(args: argparse.Namespace) -> int:
    from toa5g._store import RECORDS, latest_records, read_records
    from toa5g.sweep import run_sweep

    config = load_config(args.config) if args.config else {}
    grid = _grid(args, config)
    out = args.out or config.get("out")
    if not out:
        raise ValueError("toa5g sweep needs --out DIR (the results folder; rerunning into it resumes)")
    backend = args.backend or config.get("backend") or "process"
    check_backend(backend, args.workers or config.get("workers"), args.address or config.get("address"))
    missing = grid.resolved_sequences()[1]
    if missing:
        print(f"sequences not found, skipped: {', '.join(missing)}", file=sys.stderr)
    if args.dry_run:
        specs = grid.runs()
        done = latest_records(read_records(Path(out) / RECORDS))
        for s in specs:
            status = done.get(s.run_id, {}).get("status", "todo")
            print(f"{s.run_id}  {status:5s}  {s.label}")
        print(f"{len(specs)} runs, {sum(s.run_id in done for s in specs)} recorded in {out}")
        return 0
    try:
        outcome = run_sweep(grid, out, backend=backend, workers=args.workers or config.get("workers"),
                            address=args.address or config.get("address"), retry_failed=args.retry_failed,
                            progress=not args.no_progress, export_dir=args.export_dir, rrd_dir=args.rrd_dir)
    except KeyboardInterrupt:
        n = len(read_records(Path(out) / RECORDS))
        print(f"\ninterrupted: {n} records kept in {out}; rerun the same command to do the rest", file=sys.stderr)
        return 130
    print(f"toa5g sweep: {outcome.total} runs in {out}: {outcome.ran} ran ({outcome.failed} failed), "
          f"{outcome.skipped} already recorded; {outcome.wall_s:.1f} s wall, backend {backend}")
    if not args.no_report:
        _print_report(out, args)
    failed = [r for r in outcome.records if r["status"] != "ok"]
    if failed:
        print(f"{len(failed)} runs failed (see {Path(out) / 'report.md'}; --retry-failed reruns them)",
              file=sys.stderr)
        return 1
    return 0


def _print_report(folder: str, args: argparse.Namespace) -> None:
    from toa5g.report import comparison_text, write_report

    report = write_report(folder, evaluate=args.evaluate, paper_csv=args.paper_results,
                          timing_csv=args.paper_timing, figures=not args.no_figures)
    print(f"report: {report.folder / 'report.md'} ({len(report.files)} files)")
    for setup in sorted({r.setup for r in report.rows}):
        print(f"{setup}:\n" + comparison_text([r for r in report.rows if r.setup == setup]))


def run_report_command(args: argparse.Namespace) -> int:
    _print_report(args.folder, args)
    return 0
